"""Behaviours beyond the paper, each on its own and through `Pipeline.step`: cohesion pull, lost
follower, informed regroup, heading search; and `faithful = true` switching all of them off."""

import math

import numpy as np
import pytest

from pacnav_onboard.config.schema import from_mapping
from pacnav_onboard.config.settings import OnboardConfig, PlannerSettings
from pacnav_onboard.core.messages import DetectionFrame, OwnState
from pacnav_onboard.core.pipeline import Pipeline
from pacnav_onboard.core.planning.cohesion import cohesion_pull
from pacnav_onboard.core.planning.heading_search import search_yaw, wrap_angle
from pacnav_onboard.core.planning.lost_follower import LostFollower
from pacnav_onboard.core.planning.regroup import Regroup
from pacnav_onboard.core.planning.stall import Stall

P0 = np.zeros(2)
DT = 0.05
S = PlannerSettings()   # R^f = 4, K^n = 1.2, look-ahead 1.5


# --- cohesion -------------------------------------------------------------------------------------------

def pull(neighbours, weight=0.5, ramp_m=2.0):
    return cohesion_pull(P0, np.array(neighbours, float).reshape(-1, 2), weight, 1.2, 4.0, ramp_m, 1.5)


def test_cohesion_is_zero_within_the_proximity_radius_of_the_centroid():
    assert np.allclose(pull([[3.9, 0.0]]), 0.0)
    assert np.allclose(pull([[8.0, 0.0], [-8.0, 0.5]]), 0.0)   # centroid (0, 0.25): together already
    assert np.allclose(pull([]), 0.0)


def test_cohesion_ramps_up_beyond_the_proximity_radius_then_is_capped_at_the_lookahead():
    # centroid 5 m away: fade (5 − 4)/2 = 0.5 → 0.5 · 1.2 · 0.5 · 1.5 = 0.45 m/s towards it
    assert np.allclose(pull([[0.0, 5.0]]), [0.0, 0.45])
    # 6 m and beyond: full, 0.5 · 1.2 · 1.5 = 0.9 m/s, however far
    assert np.allclose(pull([[-6.0, 0.0]]), [-0.9, 0.0])
    assert np.allclose(pull([[-20.0, 0.0], [-30.0, 0.0]]), [-0.9, 0.0])


def test_a_follower_is_steered_towards_the_group_but_never_braked():
    along_x = np.array([1.0, 0.0])
    # centroid behind and to the left: only the sideways part is kept
    n = cohesion_pull(P0, np.array([[-10.0, 10.0]]), 0.5, 1.2, 4.0, 2.0, 1.5, steer_only_along_enu=along_x)
    assert n[0] == pytest.approx(0.0) and n[1] == pytest.approx(0.9 / math.sqrt(2))
    # ahead and to the left: kept whole
    n = cohesion_pull(P0, np.array([[10.0, 10.0]]), 0.5, 1.2, 4.0, 2.0, 1.5, steer_only_along_enu=along_x)
    assert np.allclose(n, [0.9 / math.sqrt(2), 0.9 / math.sqrt(2)])


def test_cohesion_aims_at_the_centroid_of_all_neighbours():
    n = pull([[10.0, 10.0], [10.0, -10.0]])
    assert n[0] > 0 and n[1] == pytest.approx(0.0)


# --- lost follower --------------------------------------------------------------------------------------

NONE = np.zeros((0, 2))


def test_lost_follower_flies_to_the_extrapolated_last_target_then_searches():
    lost = LostFollower()
    lost.observe(P0, np.array([[5.0, 0.0]]), np.array([5.0, 0.0]), np.array([1.0, 0.0]))
    n, mode = lost.navigate(0.0, P0, NONE, S)
    assert mode == "lost"
    assert np.allclose(lost.aim_enu_m, [5.0 + S.lost_extrapolate_s, 0.0])
    assert n[0] == pytest.approx(1.2 * 1.5) and n[1] == pytest.approx(0.0)
    n, mode = lost.navigate(1.0, np.array([6.5, 0.0]), NONE, S)   # 0.5 m from the aim (7, 0)
    assert mode == "search" and np.allclose(n, 0.0)
    n, mode = lost.navigate(2.0, P0, NONE, S)                     # a search lasts until a target is seen
    assert mode == "search"


def test_lost_follower_searches_where_it_is_after_the_timeout():
    lost = LostFollower()
    lost.observe(P0, np.array([[5.0, 0.0]]), np.array([5.0, 0.0]), np.zeros(2))
    assert lost.navigate(0.0, np.array([-20.0, 0.0]), NONE, S)[1] == "lost"
    assert lost.navigate(S.lost_timeout_s - 0.1, np.array([-20.0, 0.0]), NONE, S)[1] == "lost"
    assert lost.navigate(S.lost_timeout_s, np.array([-20.0, 0.0]), NONE, S)[1] == "search"


def test_a_search_that_finds_no_one_ends_in_a_leg_the_way_the_swarm_took_it_then_searches_again():
    lost = LostFollower()
    lost.observe(np.array([0.0, -6.0]), np.array([[0.0, -2.0]]), np.array([0.0, -2.0]), np.array([1.0, 0.0]))
    # followed from (0, -6) north to (0, 2): the target's last velocity (east) is one instant's, not the way
    lost.observe(np.array([0.0, 2.0]), np.array([[5.0, 0.0]]), np.array([5.0, 0.0]), np.array([1.0, 0.0]))
    at = np.array([5.0 + S.lost_extrapolate_s, 0.0])                 # on the aim
    assert lost.navigate(0.0, at, NONE, S)[1] == "search"
    assert lost.navigate(S.lost_search_s - 0.1, at, NONE, S)[1] == "search"
    n, mode = lost.navigate(S.lost_search_s, at, NONE, S)
    way = (at - [0.0, -6.0]) / np.hypot(*(at - [0.0, -6.0]))
    assert mode == "lost" and np.allclose(lost.aim_enu_m, at + S.lost_leg_m * way)
    assert np.allclose(n / np.hypot(*n), way) and np.hypot(*n) == pytest.approx(1.2 * 1.5)
    end = lost.aim_enu_m
    assert lost.navigate(S.lost_search_s + 5.0, end, NONE, S)[1] == "search"             # the leg's end
    assert lost.navigate(2 * S.lost_search_s + 5.0 - 0.1, end, NONE, S)[1] == "search"
    assert lost.navigate(2 * S.lost_search_s + 5.0, end, NONE, S)[1] == "lost"            # the next leg
    way = (end - [0.0, -6.0]) / np.hypot(*(end - [0.0, -6.0]))
    assert np.allclose(lost.aim_enu_m, end + S.lost_leg_m * way)


def test_a_search_goes_on_in_place_when_the_follower_has_come_no_way_or_legs_are_off():
    for start, settings in ((np.array([5.0, 1.0]), S), (np.array([-20.0, 0.0]), PlannerSettings(lost_leg_m=0.0))):
        lost = LostFollower()
        lost.observe(start, np.array([[5.0, 0.0]]), np.array([5.0, 0.0]), np.zeros(2))
        at = np.array([5.0, 0.0])                                    # 1 m from where it first followed
        for t in (0.0, settings.lost_search_s, 3 * settings.lost_search_s):
            n, mode = lost.navigate(t, at, NONE, settings)
            assert mode == "search" and np.allclose(n, 0.0)


def test_a_new_target_ends_the_search_and_the_next_loss_aims_afresh():
    lost = LostFollower()
    lost.observe(P0, np.array([[5.0, 0.0]]), np.array([5.0, 0.0]), np.zeros(2))
    lost.navigate(0.0, np.array([5.0, 0.0]), NONE, S)
    lost.observe(P0, np.array([[0.0, 9.0]]), np.array([0.0, 9.0]), np.zeros(2))
    n, mode = lost.navigate(30.0, P0, NONE, S)
    assert mode == "lost" and np.allclose(lost.aim_enu_m, [0.0, 9.0]) and n[1] > 1.0


def test_lost_follower_without_a_target_aims_at_the_last_centroid_or_holds_while_it_sees_neighbours():
    lost = LostFollower()
    lost.observe(P0, np.array([[2.0, 2.0], [4.0, 2.0]]), None, None)
    n, mode = lost.navigate(0.0, P0, np.array([[2.0, 2.0], [4.0, 2.0]]), S)
    assert mode == "hold" and np.allclose(n, 0.0)               # taking off: histories still short
    n, mode = lost.navigate(0.5, P0, NONE, S)
    assert mode == "lost" and np.allclose(lost.aim_enu_m, [3.0, 2.0]) and n[0] > 0 and n[1] > 0


def test_lost_follower_with_nothing_ever_seen_searches_until_it_has_seen_someone():
    lost = LostFollower()
    n, mode = lost.navigate(0.0, P0, NONE, S)
    assert mode == "search" and np.allclose(n, 0.0)
    seen = np.array([[6.0, 0.0]])
    lost.observe(P0, seen, None, None)
    assert lost.navigate(0.1, P0, seen, S)[1] == "hold"
    n, mode = lost.navigate(0.2, P0, NONE, S)
    assert mode == "lost" and np.allclose(lost.aim_enu_m, [6.0, 0.0]) and n[0] > 1.0


# --- informed regroup -----------------------------------------------------------------------------------

ONE = PlannerSettings(regroup_min_neighbours=1)   # the unit tests below keep one neighbour as enough


def regroup_step(regroup, t, neighbours, settings=ONE):
    neighbours = np.array(neighbours, float).reshape(-1, 2)
    return regroup.navigate(t, P0, neighbours, np.hypot(neighbours[:, 0], neighbours[:, 1]), settings)


def test_regroup_goes_on_while_a_neighbour_is_kept():
    assert regroup_step(Regroup(), 0.0, [[-9.0, 0.0]]) is None


def test_regroup_turns_back_towards_the_neighbours_last_seen_at_the_return_speed():
    regroup = Regroup()
    regroup_step(regroup, 0.0, [[-9.0, 0.0], [-9.0, 2.0]])
    n = regroup_step(regroup, 0.1, [[-12.0, 1.0]])              # beyond regroup_distance_m: left behind
    assert np.allclose(n / np.linalg.norm(n), [-12.0 / math.hypot(12, 1), 1.0 / math.hypot(12, 1)])
    assert np.linalg.norm(n) == pytest.approx(S.regroup_return_speed_m_s)
    n = regroup_step(regroup, 0.2, [])                           # none in view: back to where they were
    assert n[0] < 0 and np.linalg.norm(n) == pytest.approx(S.regroup_return_speed_m_s)


def test_regroup_with_zero_return_speed_stops():
    settings = PlannerSettings(regroup_return_speed_m_s=0.0, regroup_min_neighbours=1)
    regroup = Regroup()
    regroup_step(regroup, 0.0, [[-5.0, 0.0]], settings)
    assert np.allclose(regroup_step(regroup, 0.1, [], settings), 0.0)


def test_regroup_is_bounded_in_time_and_followed_by_going_on():
    regroup = Regroup()
    regroup_step(regroup, 0.0, [[-5.0, 0.0]])
    assert regroup_step(regroup, 1.0, []) is not None
    assert regroup_step(regroup, 1.0 + S.regroup_wait_s - 0.1, []) is not None
    far = [[-12.0, 0.0]]                                                        # in view, not kept
    assert regroup_step(regroup, 1.0 + S.regroup_wait_s, far) is None           # time is up: go on
    assert regroup_step(regroup, 1.0 + S.regroup_wait_s + S.regroup_cooldown_s - 0.1, far) is None
    assert regroup_step(regroup, 1.0 + S.regroup_wait_s + S.regroup_cooldown_s, far) is not None


def test_a_regroup_that_ran_out_with_no_one_in_view_forgets_where_they_were():
    regroup = Regroup()
    regroup_step(regroup, 0.0, [[-5.0, 0.0]])
    assert regroup_step(regroup, 1.0, []) is not None
    assert regroup_step(regroup, 1.0 + S.regroup_wait_s, []) is None            # out of time, none in view
    for t in (S.regroup_cooldown_s, 3 * S.regroup_cooldown_s):                  # no turning back to that spot
        assert regroup_step(regroup, 1.0 + S.regroup_wait_s + t, []) is None
    assert regroup_step(regroup, 100.0, [[-12.0, 0.0]]) is not None             # until it sees one again


def test_regroup_never_waits_for_neighbours_it_has_never_seen():
    regroup = Regroup()
    assert regroup_step(regroup, 0.0, []) is None and regroup_step(regroup, 20.0, []) is None


def test_regroup_ends_as_soon_as_the_neighbours_are_back():
    regroup = Regroup()
    regroup_step(regroup, 0.0, [[-12.0, 0.0]])
    assert regroup_step(regroup, 1.0, []) is not None
    assert regroup_step(regroup, 2.0, [[-3.0, 0.0]]) is None
    assert regroup_step(regroup, 2.1, []) is not None           # no cooldown after a regroup that worked


def test_regroup_lasts_until_the_neighbours_are_within_the_rejoin_distance():
    regroup = Regroup()
    assert regroup_step(regroup, 0.0, [[-8.0, 0.0]]) is None        # within regroup_distance_m: going on
    assert regroup_step(regroup, 0.1, [[-11.0, 0.0]]) is not None
    assert regroup_step(regroup, 0.2, [[-8.0, 0.0]]) is not None    # back within 10 m, not yet within 6 m
    assert regroup_step(regroup, 0.3, [[-5.5, 0.0]]) is None


def test_regroup_counts_neighbours_against_the_minimum():
    settings = PlannerSettings()   # two by default: two informed drones flying together still regroup
    assert regroup_step(Regroup(), 0.0, [[-3.0, 0.0]], settings) is not None
    assert regroup_step(Regroup(), 0.0, [[-3.0, 0.0], [-4.0, 1.0]], settings) is None


# --- heading search -------------------------------------------------------------------------------------

def test_search_yaw_advances_at_the_rate_from_the_current_heading():
    assert search_yaw(None, 1.0, 0.5, 0.1) == pytest.approx(1.05)
    assert search_yaw(1.05, 1.05, 0.5, 0.1) == pytest.approx(1.10)


def test_search_yaw_leads_a_slow_vehicle_by_at_most_a_quarter_turn_and_wraps():
    assert search_yaw(1.6, 0.0, 0.5, 0.1) == pytest.approx(0.5 * math.pi)
    assert search_yaw(None, math.pi - 0.01, 0.5, 0.1) == pytest.approx(wrap_angle(math.pi + 0.04))
    assert search_yaw(0.0, 0.3, 0.5, 0.1) == pytest.approx(0.3)    # overshot: no backwards turn


# --- through the pipeline -------------------------------------------------------------------------------

def config(goal=None, **planner):
    return from_mapping(OnboardConfig, {"mission": {"goal_enu_m": goal}, "planner": planner})


def fly(pipeline, neighbours_at, seconds, start_s=0.0, position=(0.0, 0.0), yaw=0.0):
    """Hover at `position` (own frame = world frame) and detect the neighbours `neighbours_at(t)`
    (world, (n, 3)); returns every tick's output."""
    outs = []
    p = np.array([*position, 2.0])
    for k in range(int(round(seconds / DT))):
        t = start_s + k * DT
        world = np.asarray(neighbours_at(t), float).reshape(-1, 3)
        c, s = math.cos(yaw), math.sin(yaw)
        body = (world - p) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]).T
        outs.append(pipeline.step(OwnState(t, p, [0, 0, 0], yaw), [DetectionFrame.isotropic(t, body, 0.05)], None, t))
    return outs


def nobody(t):
    return np.zeros((0, 3))


def test_follower_modes_and_the_lost_follower_flies_on_after_its_vanished_target():
    pipeline = Pipeline(config())
    leader = lambda t: [6.0 + 0.8 * t, 0.0, 2.0]
    outs = fly(pipeline, lambda t: [leader(t)], 4.0)
    # nothing confirmed yet: search; confirmed but histories too short: hold; then follow
    assert [outs[k].diagnostics.mode for k in (0, 10, -1)] == ["search", "hold", "follow"]
    outs = fly(pipeline, nobody, 3.0, start_s=4.0)             # the leader vanishes (track deleted after 1 s)
    last = outs[-1]
    assert last.diagnostics.mode == "lost"
    # aim: the leader's last track position (≈ 9.2 m, predicted for up to 1 s) + 0.8 m/s · 2 s
    assert 10.0 < last.diagnostics.target_enu_m[0] < 12.5 and abs(last.diagnostics.target_enu_m[1]) < 0.3
    assert last.command.velocity_enu_m_s[0] > 0.9


def test_faithful_follower_holds_once_its_target_is_gone():
    pipeline = Pipeline(config(faithful=True))
    fly(pipeline, lambda t: [[6.0 + 0.8 * t, 0.0, 2.0]], 4.0)
    last = fly(pipeline, nobody, 3.0, start_s=4.0)[-1]
    assert last.diagnostics.mode == "hold" and np.allclose(last.command.velocity_enu_m_s[:2], 0.0)


def test_lost_follower_searches_once_at_its_aim():
    pipeline = Pipeline(config(lost_extrapolate_s=0.0))
    fly(pipeline, lambda t: [[5.0, 0.0, 2.0]] if t < 0.5 else [[5.0 + 0.8 * (t - 0.5), 0.0, 2.0]], 3.0)
    lost = fly(pipeline, nobody, 2.0, start_s=3.0)[-1].diagnostics
    aim = lost.target_enu_m
    out = fly(pipeline, nobody, 0.5, start_s=5.0, position=tuple(aim))[-1]   # arrived there
    assert out.diagnostics.mode == "search" and np.allclose(out.command.velocity_enu_m_s[:2], 0.0, atol=1e-6)


def test_informed_drone_waits_for_followers_left_behind_and_the_faithful_one_flies_on():
    follower = lambda t: [-3.0, 0.0, 2.0]
    new, old = Pipeline(config([100.0, 0.0])), Pipeline(config([100.0, 0.0], faithful=True))
    for pipeline in (new, old):
        fly(pipeline, lambda t: [follower(t)], 2.0)
    wait = fly(new, nobody, 2.0, start_s=2.0)[-1]
    going = fly(old, nobody, 2.0, start_s=2.0)[-1]
    assert wait.diagnostics.mode == "wait" and wait.command.velocity_enu_m_s[0] < -0.2   # back towards (−3, 0)
    assert going.diagnostics.mode == "informed"
    assert going.command.velocity_enu_m_s[0] == pytest.approx(0.3 * 1.2 * 1.5, rel=1e-3)  # V^m floor of eq. (5)


def test_an_informed_drone_that_gave_up_on_its_followers_flies_on_unslowed():
    pipeline = Pipeline(config([100.0, 0.0], stall_escape=False))   # it hovers here: no stall to escape
    fly(pipeline, lambda t: [[-3.0, 0.0, 2.0]], 2.0)
    outs = fly(pipeline, nobody, S.regroup_wait_s + 2.0, start_s=2.0)   # the regroup runs out: none in view
    last = outs[-1]
    assert last.diagnostics.mode == "informed"
    # eq. (5) gives V^m with no one in view (0.54 m/s); alone, the drone flies at the speed limit
    assert last.command.velocity_enu_m_s[0] == pytest.approx(S.max_speed_m_s, rel=1e-3)
    seen = fly(pipeline, lambda t: [[-9.0, 0.0, 2.0], [-9.0, 1.0, 2.0]], 2.0, start_s=4.0 + S.regroup_wait_s)[-1]
    assert seen.command.velocity_enu_m_s[0] < 0.6   # followers in view again: eq. (5)'s slow-down (or a regroup)


def test_a_drone_is_stalled_once_it_has_stayed_near_one_point_for_the_window():
    stall = Stall()
    assert not stall.stalled(0.0, P0, S)
    assert not stall.stalled(S.stall_window_s - 0.1, np.array([0.9 * S.stall_distance_m, 0.0]), S)
    assert stall.stalled(S.stall_window_s, np.array([0.0, 0.9 * S.stall_distance_m]), S)
    assert not stall.stalled(S.stall_window_s + 0.1, np.array([1.1 * S.stall_distance_m, 0.0]), S)   # it left
    assert not stall.stalled(2 * S.stall_window_s, np.array([1.1 * S.stall_distance_m, 0.0]), S)
    assert stall.stalled(2 * S.stall_window_s + 0.1, np.array([1.1 * S.stall_distance_m, 0.0]), S)


def test_an_informed_drone_held_in_place_flies_unslowed_and_the_faithful_one_at_v_m():
    two_far = lambda t: [[-9.0, 0.0, 2.0], [-9.0, 1.0, 2.0]]   # kept (within 10 m), far enough for V^m
    new, old = Pipeline(config([100.0, 0.0])), Pipeline(config([100.0, 0.0], faithful=True))
    early_new, late_new = (fly(new, two_far, S.stall_window_s + 1.0)[k] for k in (40, -1))
    late_old = fly(old, two_far, S.stall_window_s + 1.0)[-1]
    v_m = 0.3 * 1.2 * 1.5   # V^m K^n · look-ahead, eq. (5)
    assert early_new.command.velocity_enu_m_s[0] == pytest.approx(v_m, rel=1e-3)   # 2 s in: not yet stalled
    assert late_new.command.velocity_enu_m_s[0] == pytest.approx(S.max_speed_m_s, rel=1e-3)
    assert late_old.command.velocity_enu_m_s[0] == pytest.approx(v_m, rel=1e-3)


def test_informed_drone_is_pulled_towards_the_followers_it_sees():
    followers = lambda t: [[-5.0, 2.0, 2.0], [-5.0, 3.0, 2.0]]   # kept: within the rejoin distance
    with_pull = fly(Pipeline(config([100.0, 0.0], cohesion_informed_weight=0.15)), followers, 2.0)[-1].command.velocity_enu_m_s
    without = fly(Pipeline(config([100.0, 0.0], cohesion=False)), followers, 2.0)[-1].command.velocity_enu_m_s
    assert without[1] == pytest.approx(0.0, abs=1e-6)
    assert with_pull[1] > 0.05 and with_pull[0] < without[0]


def test_follower_is_pulled_towards_the_group_as_well_as_its_target():
    # target straight ahead; three more drones far to the north, too slow to be candidates
    leader = lambda t: [6.0 + 0.8 * t, 0.0, 2.0]
    group = [[0.0, 12.0, 2.0], [1.0, 12.0, 2.0], [-1.0, 12.0, 2.0]]
    scene = lambda t: [leader(t), *group]
    with_pull = fly(Pipeline(config()), scene, 4.0)[-1]
    without = fly(Pipeline(config(cohesion=False)), scene, 4.0)[-1]
    assert with_pull.diagnostics.target_id == without.diagnostics.target_id is not None
    assert abs(without.command.velocity_enu_m_s[1]) < 0.05 and with_pull.command.velocity_enu_m_s[1] > 0.2


def test_heading_turns_to_search_without_neighbours_and_faces_them_when_seen():
    # the vehicle here does not turn: the setpoint runs on at rate · dt per tick (none on the first,
    # dt = 0) from the current heading, up to a quarter turn ahead of it
    outs = fly(Pipeline(config()), nobody, 5.0, yaw=1.0)
    step = S.search_yaw_rate_rad_s * DT
    assert [o.command.yaw_rad for o in outs[:4]] == pytest.approx([1.0, 1.0 + step, 1.0 + 2 * step, 1.0 + 3 * step])
    assert outs[-1].command.yaw_rad == pytest.approx(1.0 + 0.5 * math.pi)
    seen = fly(Pipeline(config()), lambda t: [[0.0, -5.0, 2.0]], 0.5, yaw=1.0)[-1]
    assert seen.command.yaw_rad == pytest.approx(-0.5 * math.pi, abs=0.05)
    faithful = fly(Pipeline(config(faithful=True)), nobody, 0.5, yaw=1.0)[-1]
    assert faithful.command.yaw_rad == pytest.approx(1.0)


def test_faithful_ignores_every_improvement_switch():
    """faithful = true gives the paper's commands whatever the improvement keys say: the same flight
    (a leader seen, then lost; an informed drone left alone) with all of them on and all of them off."""
    on = {"faithful": True, "cohesion_informed_weight": 0.5}
    off = {"faithful": True, "cohesion": False, "detour": False, "lost_follower": False, "informed_regroup": False,
           "search_yaw_rate_rad_s": 0.0, "cohesion_informed_weight": 0.0, "gate_criterion_ii_on_tracked": False,
           "loop_aware_persistence": False, "switching_margin": 0.0}
    leader = lambda t: [[6.0 + 0.8 * t, 1.0, 2.0], [-10.0, 10.0, 2.0]] if t < 4.0 else np.zeros((0, 3))
    for goal in (None, [100.0, 0.0]):
        a, b = (fly(Pipeline(config(goal, **planner)), leader, 7.0, yaw=0.3) for planner in (on, off))
        assert [o.diagnostics.mode for o in a] == [o.diagnostics.mode for o in b]
        assert np.array_equal([o.command.velocity_enu_m_s for o in a], [o.command.velocity_enu_m_s for o in b])
        assert [o.command.yaw_rad for o in a] == [o.command.yaw_rad for o in b]
