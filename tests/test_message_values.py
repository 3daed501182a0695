"""Every field of every value is checked, named in its error, typed and frozen (docs/design.md §7)."""

import math

import numpy as np
import pytest

from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan, Track, TrackSet, VelocityCommand
from tests.builders import track_set

VALID = {
    DetectionFrame: dict(t_s=1, positions_flu_m=np.zeros((2, 3)), covariances_m2=np.zeros((2, 3, 3)),
                         identities=[4, -1]),
    Scan: dict(t_s=1, angles_rad=[0.0, 0.5], ranges_m=[1.0, np.inf], range_max_m=8),
    OwnState: dict(t_s=1, position_enu_m=np.zeros(3), velocity_enu_m_s=np.zeros(3), yaw_rad=0),
    VelocityCommand: dict(velocity_enu_m_s=np.zeros(3), yaw_rad=0),
    TrackSet: dict(track_ids=(3, 5), t_s=[1, 1], position_enu_m=np.zeros((2, 3)), velocity_enu_m_s=np.zeros((2, 3)),
                   position_covariance_m2=np.zeros((2, 3, 3)), identities=[9, -1], last_update_s=[0.5, np.nan]),
}
ARRAY_FIELDS = [(cls, name) for cls, fields in VALID.items() for name, value in fields.items()
                if np.ndim(value) > 0 and name != "track_ids"]


@pytest.mark.parametrize("cls, name", ARRAY_FIELDS, ids=[f"{c.__name__}.{n}" for c, n in ARRAY_FIELDS])
def test_a_field_of_the_wrong_shape_is_named_in_the_error(cls, name):
    wrong = np.zeros(np.shape(VALID[cls][name]) + (2,))
    with pytest.raises(ValueError, match=rf"^{name}: expected shape"):
        cls(**{**VALID[cls], name: wrong})


@pytest.mark.parametrize("cls", list(VALID), ids=lambda c: c.__name__)
def test_values_are_typed_and_frozen(cls):
    value = cls(**VALID[cls])
    for name in VALID[cls]:
        field = getattr(value, name)
        if isinstance(field, np.ndarray):
            assert field.dtype == (np.int64 if name == "identities" else np.float64), name
            assert not field.flags.writeable and field.flags.c_contiguous, name
        elif name != "track_ids":
            assert type(field) is float, name


def test_a_scan_needs_a_finite_positive_maximum_range():
    for range_max_m in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="^range_max_m: must be finite and > 0"):
            Scan(0.0, [0.0], [1.0], range_max_m)
    assert Scan(0.0, [0.0], [0.3], 0.5).range_max_m == 0.5


def test_a_track_set_built_from_tracks_gives_them_back():
    tracks = [Track(3, 1.5, np.array([1.0, 2.0, 3.0]), np.array([0.5, -0.5, 0.1]), np.diag([1.0, 2.0, 3.0]),
                    identity=9, last_update_s=1.25)]
    (back,) = track_set(tracks)
    assert (back.track_id, back.t_s, back.identity, back.last_update_s) == (3, 1.5, 9, 1.25)
    assert back.position_enu_m.tolist() == [1.0, 2.0, 3.0] and back.velocity_enu_m_s.tolist() == [0.5, -0.5, 0.1]
    assert back.position_covariance_m2.tolist() == np.diag([1.0, 2.0, 3.0]).tolist()
    assert track_set(tracks).identities.dtype == np.int64
    assert TrackSet(**{**VALID[TrackSet], "identities": [9.0, -1.0]}).identities.dtype == np.int64
    empty = track_set([])
    assert empty.position_enu_m.shape == (0, 3) and empty.position_covariance_m2.shape == (0, 3, 3)


def test_an_isotropic_frame_has_the_variance_of_its_standard_deviation():
    frame = DetectionFrame.isotropic(0.0, [1.0, 2.0, 3.0], 0.5)
    assert frame.positions_flu_m.tolist() == [[1.0, 2.0, 3.0]] and frame.identities.tolist() == [-1]
    assert frame.covariances_m2.tolist() == [(0.25 * np.eye(3)).tolist()]
    assert DetectionFrame.isotropic(0.0, [[1.0, 2.0, 3.0]], 0.5, identities=[7]).identities.tolist() == [7]
