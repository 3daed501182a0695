"""Property tests: degenerate inputs never give NaN or an exception (hypothesis)."""

import numpy as np
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from pacnav_onboard.core.planning.avoidance import avoidance_vector
from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan
from pacnav_onboard.core.planning.path_metrics import path_persistence, path_similarity, path_steps, path_straightness
from pacnav_onboard.core.pipeline import Pipeline
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.config.schema import from_mapping

coordinate = st.floats(-50, 50, allow_nan=False).map(lambda v: round(v, 1))   # rounding makes coincident points likely
maybe_missing = st.one_of(coordinate, st.just(float("nan")))


@settings(max_examples=200, deadline=None)
@given(arrays(float, st.tuples(st.integers(0, 12), st.integers(2, 9), st.just(2)), elements=maybe_missing))
def test_metrics_are_finite_and_bounded(samples):
    steps = path_steps(samples, 0.02)
    gamma, sigma, straight = path_persistence(steps), path_similarity(steps), path_straightness(steps)
    assert np.all(np.isfinite(gamma)) and np.all((gamma >= -1 - 1e-9) & (gamma <= 1 + 1e-9))
    assert np.all(np.isfinite(sigma)) and np.all(np.abs(sigma) <= 1 + 1e-9)
    assert np.all((straight >= 0) & (straight <= 1))


@settings(max_examples=200, deadline=None)
@given(arrays(float, st.tuples(st.integers(0, 300), st.just(2)), elements=coordinate),
       st.tuples(coordinate, coordinate))
def test_avoidance_is_finite_for_coincident_and_many_obstacles(obstacles, previous):
    c = avoidance_vector(np.zeros(2), obstacles, np.array(previous), 1.0, 1.5, 1.0, 0.05, 0.05)
    assert c.shape == (2,) and np.all(np.isfinite(c))


def neighbour_sets():
    static = arrays(float, st.tuples(st.integers(0, 6), st.just(3)), elements=coordinate)
    return st.one_of(static, st.just(np.zeros((1, 3))), st.just(np.array([[5.0, 0, 0]] * 3)))


@settings(max_examples=40, deadline=None)
@given(neighbour_sets(), st.booleans(), st.booleans(), st.sampled_from([0.0, 1.0]))
def test_pipeline_commands_are_finite_and_saturated(neighbours, informed, faithful, speed):
    """Coincident neighbours, neighbours on top of the drone, zero motion, empty inputs: a finite
    command within the speed limits, informed or not, faithful rules or improved."""
    config = from_mapping(OnboardConfig, {"mission": {"goal_enu_m": [20.0, 0.0]} if informed else {},
                                          "planner": {"faithful": faithful}})
    pipeline = Pipeline(config)
    rng = np.random.default_rng(0)
    for k in range(60):
        t = k * 0.05
        own = OwnState(t, [speed * t, 0, 1.5], [speed, 0, 0], 0.0)
        moved = neighbours + np.array([speed * t, 0, 0]) - own.position_enu_m
        frames = [DetectionFrame.isotropic(t, moved + rng.normal(0, 0.05, moved.shape), 0.1)] if k % 2 else []
        scan = Scan(t, np.linspace(-np.pi, np.pi, 36, endpoint=False), np.where(np.arange(36) % 9 == 0, 0.0, np.inf), 30.0)
        out = pipeline.step(own, frames, scan if k % 3 else None, t)
        v = out.command.velocity_enu_m_s
        assert np.all(np.isfinite(v)) and np.isfinite(out.command.yaw_rad)
        assert np.linalg.norm(v[:2]) <= config.planner.max_speed_m_s + 1e-9
        assert abs(v[2]) <= config.planner.max_vertical_speed_m_s + 1e-9


def test_pipeline_handles_hundreds_of_neighbours():
    pipeline = Pipeline(OnboardConfig())
    rng = np.random.default_rng(1)
    grid = np.stack(np.meshgrid(np.arange(-30, 30, 3.0), np.arange(-30, 30, 3.0)), -1).reshape(-1, 2)
    positions = np.concatenate([grid, np.zeros((len(grid), 1))], axis=1)[:300]
    for k in range(40):
        t = k * 0.05
        frame = DetectionFrame.isotropic(t, positions + [0.5 * t, 0, 0] + rng.normal(0, 0.05, positions.shape), 0.1)
        out = pipeline.step(OwnState(t, [0, 0, 2], [0, 0, 0], 0.0), [frame], None, t)
    assert out.diagnostics.track_count > 250
    assert np.all(np.isfinite(out.command.velocity_enu_m_s))
    assert out.diagnostics.target_id is not None   # everyone flies east: a candidate is elected
