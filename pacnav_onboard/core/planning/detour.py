"""Detour: turn n towards the nearest direction the scan shows free, before the drone is in a trunk pocket.

Beyond the paper (docs/design.md §4, improvements). The paper's avoidance (eq. (6)–(8)) acts only within
R^o of a trunk and only pushes; when n points into a gap narrower than the drone keeps around itself, or
into a pocket between trunks, n and c cancel and the drone dithers in place (in the `dense` forest, the
follower left behind in most failed runs). This looks `lookahead_m` ahead along n: if a scan obstacle
lies within `clearance_m` of that segment, n is turned, keeping its norm, to the nearest direction whose
segment is clear; while a detour lasts it keeps turning to the same side, so that it does not swap
sides every tick in front of a trunk it sees head-on, but only up to a quarter turn: a larger turn to
the committed side points back the way the drone came, and in a pocket of trunks it then dithers between
that and the avoidance until the timeout (`dense`, 4 informed, seeds 7016, 7021, 7048: the straggler was
an informed drone held there), so beyond it the smallest turn either side is taken.
The avoidance stays in charge near trunks and drones; neighbours are not obstacles here (they move).
Only an n that aims at a place is turned (`Navigator.detours`); a steering sum such as boids' is not.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel

STEP_RAD = math.radians(5.0)   # angular resolution of the search, fine against a 2° LiDAR
COMMIT_MAX_RAD = 0.5 * math.pi  # the largest turn the committed side is kept for


def detour(position_enu_m: np.ndarray, n_enu_m_s: np.ndarray, obstacles_enu_m: np.ndarray, lookahead_m: float,
           clearance_m: float, side: int) -> tuple[np.ndarray, int]:
    """(n turned to the nearest clear direction, the side turned to: +1 counter-clockwise, −1 clockwise,
    0 when n was clear and is returned unchanged). `side` is the previous tick's; a zero n stays zero,
    and when no direction is clear n is returned unchanged (the avoidance then decides)."""
    obstacles = np.ascontiguousarray(obstacles_enu_m, dtype=float).reshape(-1, 2)
    speed = math.hypot(float(n_enu_m_s[0]), float(n_enu_m_s[1]))
    if speed < 1e-9 or not len(obstacles):
        return n_enu_m_s, 0
    heading = math.atan2(float(n_enu_m_s[1]), float(n_enu_m_s[0]))
    turn = _clear_turn(float(position_enu_m[0]), float(position_enu_m[1]), heading, obstacles, float(lookahead_m),
                       float(clearance_m), int(side), STEP_RAD)
    if turn == 0.0 or not math.isfinite(turn):
        return n_enu_m_s, 0
    return speed * np.array([math.cos(heading + turn), math.sin(heading + turn)]), (1 if turn > 0.0 else -1)


@kernel
def _blocked(p_x, p_y, d_x, d_y, obstacles, lookahead_m, clearance_m):
    """Whether an obstacle lies within clearance of the segment p → p + lookahead·d (ahead of p only)."""
    for k in range(obstacles.shape[0]):
        r_x, r_y = obstacles[k, 0] - p_x, obstacles[k, 1] - p_y
        along = r_x * d_x + r_y * d_y
        if 0.0 < along < lookahead_m and abs(r_x * d_y - r_y * d_x) < clearance_m:
            return True
    return False


@kernel
def _clear_turn(p_x, p_y, heading, obstacles, lookahead_m, clearance_m, side, step_rad):
    """The turn (rad, signed) that makes the segment clear: 0 when straight ahead is; while a detour
    lasts (`side` ≠ 0) the smallest one on that side up to a quarter turn; otherwise (and beyond) the
    smallest on either side (counter-clockwise on a tie); NaN when nothing is clear."""
    steps = int(math.pi / step_rad)
    if side != 0:
        for k in range(int(COMMIT_MAX_RAD / step_rad) + 1):
            turn = side * k * step_rad
            if not _blocked(p_x, p_y, math.cos(heading + turn), math.sin(heading + turn), obstacles,
                            lookahead_m, clearance_m):
                return turn
    for k in range(steps + 1):
        for sign in (1.0, -1.0):
            if k == 0 and sign < 0:
                continue
            turn = sign * k * step_rad
            if not _blocked(p_x, p_y, math.cos(heading + turn), math.sin(heading + turn), obstacles,
                            lookahead_m, clearance_m):
                return turn
    return math.nan
