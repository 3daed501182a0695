"""Recent own poses, to rotate each detection with the drone's pose at the detection's timestamp
(docs/design.md §3): a frame captured 100 ms ago while yawing at 1 rad/s is 0.1 rad off with the current pose."""

from __future__ import annotations

import bisect
from collections import deque

import numpy as np

from pacnav_onboard.core.angles import wrap_angle
from pacnav_onboard.core.messages import OwnState


def _time(state: OwnState) -> float:
    return state.t_s


class PoseBuffer:
    def __init__(self, span_s: float = 2.0) -> None:
        self.span_s = span_s
        self._states: deque[OwnState] = deque()

    def add(self, state: OwnState) -> None:
        if self._states and state.t_s <= self._states[-1].t_s:
            if state.t_s == self._states[-1].t_s:
                self._states[-1] = state
            return   # out-of-order own states carry nothing newer
        self._states.append(state)
        while self._states[0].t_s < state.t_s - self.span_s:
            self._states.popleft()

    def pose_at(self, t_s: float) -> tuple[np.ndarray, float]:
        """(position_enu_m, yaw_rad) at `t_s`: linear in position, shortest arc in yaw; clamped to the
        oldest or newest pose outside the buffer."""
        states = self._states
        if not states:
            raise LookupError("no own state yet")
        k = bisect.bisect_left(states, t_s, key=_time)
        if k == 0:
            return states[0].position_enu_m, states[0].yaw_rad
        if k == len(states):
            return states[-1].position_enu_m, states[-1].yaw_rad
        if states[k].t_s == t_s:   # the common case in lock-step simulation; exact, where w = 1 may round
            return states[k].position_enu_m, states[k].yaw_rad
        a, b = states[k - 1], states[k]
        w = (t_s - a.t_s) / (b.t_s - a.t_s)
        dyaw = wrap_angle.py_func(b.yaw_rad - a.yaw_rad)
        return a.position_enu_m + w * (b.position_enu_m - a.position_enu_m), a.yaw_rad + w * dyaw
