"""What `PathHistories.positions` hands out: every track or the ones asked for, in that order, read-only."""

import numpy as np
import pytest

from pacnav_onboard.core.messages import Track
from pacnav_onboard.core.planning.path_history import PathHistories
from tests.builders import track_set


def test_positions_of_all_tracks_or_of_those_asked_for_are_read_only_views():
    h = PathHistories(window_s=1.0, sample_s=0.5)
    h.update(track_set(Track(i, 0.0, np.array([float(i), 0.0, 0.0]), np.zeros(3), np.eye(3)) for i in (4, 7)), 0.0)
    every = h.positions()
    assert every.shape == (2, 3, 2) and every[:, 0, 0].tolist() == [4.0, 7.0]
    assert h.positions((7, 4))[:, 0, 0].tolist() == [7.0, 4.0]
    assert h.positions((4, 7))[:, 0, 0].tolist() == [4.0, 7.0]     # every track in order: the array itself
    for view in (every, h.positions((4, 7)), h.positions((7,))):
        with pytest.raises(ValueError):
            view[0, 0, 0] = 1.0
