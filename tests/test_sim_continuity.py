"""Track continuity against ground truth on hand-made ticks: coverage counts only truly visible
neighbours (the simulator's visibility test, occlusion included), swaps, fragmentations (not duplicates),
ghosts, and track positions taken relative to the observer's own local position."""

import types

import numpy as np

from pacnav_onboard.core.messages import Track
from pacnav_onboard.core.pipeline import Diagnostics
from sim_bridge.continuity import ContinuityProbe
from sim_bridge.scenario import scenario_from_mapping
from sim_bridge.world import Forest
from tests.builders import track_set

# drone 0 observes; drone 1 is 5 m east in the open, drone 2 is 5 m north behind a trunk
TRUNK = types.SimpleNamespace(forest=Forest.from_trees((50, 50), [[10.0, 12.5]], [0.5]))
POSITIONS = np.array([[10.0, 10.0, 2.0], [15.0, 10.0, 2.0], [10.0, 15.0, 2.0]])
YAWS = np.zeros(3)
SCENARIO = scenario_from_mapping({"name": "probe", "swarm": {"count": 3, "informed": 1}})
DRIFT = np.array([0.7, -0.4, 0.0])   # where every drone believes it is (its local frame), whatever the truth
LOCAL = np.tile(DRIFT, (3, 1))   # own local positions: tracks are taken relative to these


def diagnostics(tracks):
    """Observer-relative tracks {id: (east, north)} offsets from the observer's true position."""
    ts = track_set(Track(i, 0.0, DRIFT + [east, north, 0.0], np.zeros(3), np.eye(3))
                     for i, (east, north) in sorted(tracks.items()))
    return Diagnostics(informed=False, target_id=None, target_enu_m=None, target_switched=False,
                       candidate_scores={}, track_count=len(ts), obstacle_count=0,
                       navigation_enu_m_s=np.zeros(2), avoidance_enu_m_s=np.zeros(2), tracks=ts)


def feed(probe, *observer_ticks):
    for t, tracks in enumerate(observer_ticks):
        probe(TRUNK, t * 0.05, POSITIONS, YAWS, LOCAL, [diagnostics(tracks), diagnostics({}), diagnostics({})])


def test_coverage_counts_the_truly_visible_neighbours_only():
    probe = ContinuityProbe(SCENARIO, 1.0)
    feed(probe, {5: (5.2, 0.3), 6: (0.0, 5.0)}, {6: (0.0, 5.0)}, {5: (6.5, 0.0)})
    # visible pairs per tick: 0→1, 1→0, 1→2, 2→1 (the trunk hides 2 from 0); drones 1 and 2 have no
    # tracks. Observer 0 covers drone 1 at tick 0 only: the track on hidden drone 2 adds nothing, the
    # one 1.5 m off at tick 2 is beyond the match radius.
    assert probe.visible == 3 * 4
    assert probe.covered == 1
    assert probe.track_ticks == 4 and probe.ghost_ticks == 1
    assert ContinuityProbe(SCENARIO, 1.6).covered == 0    # (a fresh probe has counted nothing)


def test_a_track_moving_from_one_drone_to_another_is_a_swap():
    probe = ContinuityProbe(SCENARIO, 1.0)
    feed(probe, {5: (5.0, 0.0)}, {5: (5.0, 0.0)}, {5: (3.0, 3.0)}, {5: (0.2, 5.0)}, {5: (0.2, 5.0)})
    assert probe.swaps == 1                 # 1 → (near nobody) → 2: one swap, counted once
    assert probe.fragmentations == 0


def test_a_neighbour_tracked_anew_is_a_fragmentation_but_a_duplicate_is_not():
    probe = ContinuityProbe(SCENARIO, 1.0)
    feed(probe, {5: (5.0, 0.0)}, {5: (5.4, 0.0), 7: (4.9, 0.0)}, {5: (5.5, 0.0), 7: (5.0, 0.0)})
    assert probe.fragmentations == 0        # 7 is nearer, but 5 still covers drone 1: a duplicate
    feed(probe, {7: (5.0, 0.0)})
    assert probe.fragmentations == 1        # 5 ended: drone 1 goes on under another id
    feed(probe, {7: (7.0, 0.0), 9: (5.0, 0.0)})
    assert probe.fragmentations == 2        # 7 still alive but drifted off: 9 is a new track on drone 1
    feed(probe, {9: (5.0, 0.0)}, {}, {9: (5.0, 0.0)})
    assert probe.fragmentations == 2        # uncovered for a tick, then the same id again: no break
    assert probe.swaps == 0
