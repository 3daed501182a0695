"""Values built by hand for tests."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from pacnav_onboard.core.messages import Track, TrackSet


def track_set(tracks: Iterable[Track]) -> TrackSet:
    """The set holding `tracks` (in the order given), as the tracker would hand it over."""
    tracks = tuple(tracks)
    return TrackSet(tuple(t.track_id for t in tracks), [t.t_s for t in tracks],
                    np.reshape([t.position_enu_m for t in tracks], (-1, 3)),
                    np.reshape([t.velocity_enu_m_s for t in tracks], (-1, 3)),
                    np.reshape([t.position_covariance_m2 for t in tracks], (-1, 3, 3)),
                    np.array([t.identity for t in tracks], dtype=np.int64), [t.last_update_s for t in tracks])


def random_histories(rng: np.random.Generator) -> np.ndarray:
    """(n, 9, 2) path histories, newest slot first: random walks, some hovering, with gaps and empty rows."""
    n = int(rng.integers(0, 8))
    steps = rng.normal(0, 0.4, (n, 9, 2)) * (rng.random((n, 1, 1)) < 0.8)
    samples = np.cumsum(steps, axis=1)
    samples[rng.random((n, 9)) < 0.2] = np.nan
    samples[rng.random(n) < 0.1] = np.nan
    return samples
