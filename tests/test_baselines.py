"""Baseline navigators: the rule each one implements, the shared speed cap, the registry."""

import dataclasses
import typing
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pacnav_onboard.core.messages import Track
from pacnav_onboard.core.planning.navigator import NavigationContext
from pacnav_onboard.core.planning.navigators import NAVIGATORS, make_navigator
from pacnav_onboard.core.planning.pacnav import PacnavNavigator
from pacnav_onboard.core.planning.path_history import PathHistories
from pacnav_onboard.config.settings import (
    BoidsSettings, CouzinSettings, NavigatorName, OnboardConfig, PlannerSettings,
)
from pacnav_onboard.core.planning.baselines import BoidsNavigator, CouzinNavigator, NearestNavigator
from tests.builders import track_set

S = PlannerSettings()


def track(i, xy, v=(0.0, 0.0)):
    return Track(i, 0.0, np.array([*xy, 2.0]), np.array([*v, 0.0]), np.eye(3) * 0.01)


def context(tracks, goal=None, position=(0.0, 0.0), velocity=(0.0, 0.0)):
    return NavigationContext(
        t_s=0.0, position_enu_m=np.array(position, float), velocity_enu_m_s=np.array(velocity, float),
        previous_command_enu_m_s=np.zeros(2), tracks=track_set(tracks), histories=PathHistories(4.0, 0.5),
        goal_enu_m=None if goal is None else np.array(goal, float), settings=S)


def unit(v):
    return np.asarray(v) / np.linalg.norm(v)


def config_for(name, **sections):
    return dataclasses.replace(OnboardConfig(), planner=dataclasses.replace(S, navigator=name), **sections)


def navigator(name, **sections):
    return make_navigator(config_for(name, **sections))


def test_registry_builds_the_navigator_the_config_names():
    kinds = {"pacnav": PacnavNavigator, "nearest": NearestNavigator, "boids": BoidsNavigator,
             "couzin": CouzinNavigator}
    for name, kind in kinds.items():
        built = navigator(name)
        assert type(built) is kind and built.name == name
    assert set(NAVIGATORS) == set(kinds) == set(typing.get_args(NavigatorName))  # config accepts exactly these
    with pytest.raises(ValueError, match="unknown navigator 'ants'"):   # built in code, past validation
        make_navigator(SimpleNamespace(planner=SimpleNamespace(navigator="ants")))


def test_baselines_take_their_weights_from_their_config_sections():
    boids = BoidsSettings(cohesion_weight=0.4)
    couzin = CouzinSettings(goal_weight=2.5)
    assert navigator("boids", boids=boids).params is boids
    assert navigator("couzin", couzin=couzin).params is couzin
    assert PacnavNavigator(dataclasses.replace(S, switching_margin=0.9)).switching_margin == 0.9
    assert navigator("pacnav").switching_margin == S.switching_margin


def test_nearest_follows_the_nearest_beyond_the_proximity_radius():
    nav = NearestNavigator()
    d = nav.decide(context([track(1, (3, 0)), track(2, (0, 6)), track(3, (-9, 0))]))
    assert d.target_id == 2 and np.allclose(d.target_enu_m, (0, 6))
    assert np.allclose(unit(d.navigation_enu_m_s), (0, 1))
    hold = nav.decide(context([track(1, (3, 0)), track(2, (0, -2))]))
    assert np.allclose(hold.navigation_enu_m_s, 0) and hold.target_id is None


def test_nearest_informed_heads_for_the_goal_slowed_by_the_swarm():
    near = NearestNavigator().decide(context([track(1, (1, 1))], goal=(30, 0)))
    far = NearestNavigator().decide(context([track(1, (-12, 0))], goal=(30, 0)))
    assert near.target_id is None and np.allclose(near.target_enu_m, (30, 0))
    assert np.allclose(unit(near.navigation_enu_m_s), (1, 0))
    assert np.linalg.norm(near.navigation_enu_m_s) > np.linalg.norm(far.navigation_enu_m_s)


def test_boids_separation_alignment_cohesion_and_goal():
    nav = BoidsNavigator()
    away = nav.decide(context([track(1, (0.8, 0))])).navigation_enu_m_s
    assert away[0] < 0 and abs(away[1]) < 1e-9                  # separation dominates close by
    towards = nav.decide(context([track(1, (0, 6)), track(2, (0, 8))])).navigation_enu_m_s
    assert np.allclose(unit(towards), (0, 1))                   # cohesion towards the centroid
    aligned = nav.decide(context([track(1, (3, 0), v=(0, 1)), track(2, (-3, 0), v=(0, 1))])).navigation_enu_m_s
    assert np.allclose(unit(aligned), (0, 1))                   # alignment with the neighbours' velocity
    informed = nav.decide(context([], goal=(0, -20)))
    assert np.allclose(informed.navigation_enu_m_s, (0, -S.max_speed_m_s))
    assert np.allclose(nav.decide(context([])).navigation_enu_m_s, 0)


def test_couzin_repulsion_takes_priority_over_attraction():
    nav = CouzinNavigator(CouzinSettings(repulsion_radius_m=1.5))
    d = nav.decide(context([track(1, (1.0, 0)), track(2, (-8, 0)), track(3, (-8, 1))])).navigation_enu_m_s
    assert np.allclose(d, (-S.max_speed_m_s, 0))                 # only away from the one in the zone


def test_couzin_attraction_plus_alignment_at_constant_speed():
    nav = CouzinNavigator()
    d = nav.decide(context([track(1, (5, 0), v=(0, 1))])).navigation_enu_m_s
    assert np.allclose(d, unit([1, 1]) * S.max_speed_m_s)       # r_ij + v̂_j
    still = nav.decide(context([track(1, (5, 0))])).navigation_enu_m_s   # stationary: attraction only
    assert np.allclose(still, (S.max_speed_m_s, 0))


def test_couzin_informed_blend_with_weight_omega():
    nav = CouzinNavigator(CouzinSettings(goal_weight=1.0))
    d = nav.decide(context([track(1, (5, 0))], goal=(0, 30))).navigation_enu_m_s
    assert np.allclose(d, unit([1, 1]) * S.max_speed_m_s)       # (d̂ + ω ĝ)/‖·‖ with ω = 1
    alone = CouzinNavigator().decide(context([], goal=(0, 30))).navigation_enu_m_s
    assert np.allclose(alone, (0, S.max_speed_m_s))


def test_couzin_without_neighbours_keeps_its_heading_or_holds():
    nav = CouzinNavigator()
    assert np.allclose(nav.decide(context([], velocity=(0.3, -0.3))).navigation_enu_m_s,
                       unit([1, -1]) * S.max_speed_m_s)
    assert np.allclose(nav.decide(context([])).navigation_enu_m_s, 0)


coordinates = st.floats(-20, 20, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coordinates, coordinates, st.floats(-2, 2), st.floats(-2, 2)), max_size=8),
       st.one_of(st.none(), st.tuples(coordinates, coordinates)), st.sampled_from(["nearest", "boids", "couzin"]))
def test_every_baseline_is_finite_and_capped_at_the_planner_speed(neighbours, goal, name):
    tracks = [track(i, (x, y), (vx, vy)) for i, (x, y, vx, vy) in enumerate(neighbours)]
    n = navigator(name).decide(context(tracks, goal=goal)).navigation_enu_m_s
    assert n.shape == (2,) and np.all(np.isfinite(n))
    assert np.linalg.norm(n) <= S.max_speed_m_s + 1e-9
