"""Pictures of one run (matplotlib, Agg backend: no display needed).

Left: the forest, every drone's trajectory named at its end (informed drones drawn thicker, with a star
at the start; the end marker filled if the drone arrived, hollow if not), the goal and its arrival
circle, collision marks, and who followed whom at a few instants (an arrow from each follower to the
drone it followed, `RunResult.followed`). Beside it, outside the arena, a legend naming every drone
with its arrival time (above LEGEND_MAX_DRONES drones: the informed ones, and one line summing up the
others, which are then not named at their path ends either), and one explaining the symbols. The title
says how the run ended and how many drones arrived. Right: each drone's distance to the goal and the swarm's minimum separation over time,
with the body-contact line and the collision times.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from .metrics import separation_series  # noqa: E402
from .runner import RunResult  # noqa: E402
from .world import uav_name  # noqa: E402


FOLLOW_INSTANTS = (0.2, 0.4, 0.6, 0.8)   # fractions of the run at which the arrows are drawn
LEGEND_MAX_DRONES = 12                   # a legend line per drone fits beside the symbols up to about this


def _outcome_text(result: RunResult) -> str:
    o = result.outcome
    arrived = f"{sum(t is not None for t in o.arrival_times_s)} of {len(o.arrival_times_s)} drones arrived"
    if o.success:
        head = f"success in {o.time_to_goal_s:.1f} s: {arrived}"
    elif o.time_to_goal_s is not None:
        head = f"all arrived in {o.time_to_goal_s:.1f} s but collided"
    else:
        head = f"failed ({o.failure}): {arrived} within {result.sim_time_s:.0f} s"
    return (f"{result.scenario} · {result.controller} · seed {result.seed}\n{head} · "
            f"collisions {o.uav_uav} UAV–UAV, {o.uav_tree} UAV–tree")


def _others_label(result: RunResult, others: np.ndarray) -> str:
    """One legend line for the uninformed drones of a large swarm: how many arrived, and when."""
    times = [result.outcome.arrival_times_s[i] for i in others] if result.outcome.arrival_times_s else []
    arrived = [t for t in times if t is not None]
    when = f" (at {min(arrived):.0f}–{max(arrived):.0f} s)" if arrived else ""
    return f"{len(others)} uninformed drones: {len(arrived)} arrived{when}"


def _drone_label(result: RunResult, i: int) -> str:
    arrived = result.outcome.arrival_times_s[i] if result.outcome.arrival_times_s else None
    informed = " (informed)" if result.world.informed[i] else ""
    return f"{uav_name(i)}{informed}: " + ("not arrived" if arrived is None else f"arrived at {arrived:.0f} s")


def _draw_following(ax, result: RunResult, colours) -> None:
    """At each of FOLLOW_INSTANTS: the drones' positions (dots) and an arrow from each follower to the
    drone it followed then, in the follower's colour; the time is written at the followers' centre."""
    positions = result.positions_world_m
    ticks = [int(round(f * (len(positions) - 1))) for f in FOLLOW_INSTANTS]
    for tick, followed in zip(ticks, result.followed(ticks)):
        p = positions[tick]
        ax.plot(*p.T, marker="o", markersize=3, color="black", linestyle="none")
        followers = np.flatnonzero(followed >= 0)
        ax.quiver(*p[followers].T, *(p[followed[followers]] - p[followers]).T, color=colours[followers],
                  angles="xy", scale_units="xy", scale=1, width=0.003, headwidth=5, headlength=6, zorder=4)
        if len(followers):
            ax.annotate(f"{result.times_s[tick]:.0f} s", p[followers].mean(axis=0), fontsize=8, fontweight="bold",
                        ha="center", va="center", zorder=5, bbox=dict(boxstyle="round,pad=0.15", fc="white", alpha=0.8))
    ax.plot([], [], color="grey", marker=r"$\rightarrow$", markersize=12, linestyle="none",
            label=f"follows (at {', '.join(f'{result.times_s[k]:.0f}' for k in ticks)} s)")


def plot_run(result: RunResult, path: str | Path) -> Path:
    """Write the two-panel PNG of `result` to `path` and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = run_figure(result)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_figure(result: RunResult) -> plt.Figure:
    """The two-panel figure of `result` (the module docstring says what it shows)."""
    world, forest = result.world, result.world.forest
    positions, times = result.positions_world_m, result.times_s
    n = positions.shape[1]
    colours = plt.cm.turbo(np.linspace(0.05, 0.95, n))
    arrived = [t is not None for t in result.outcome.arrival_times_s] or [False] * n

    fig = plt.figure(figsize=(17, 6.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=(2.2, 1))
    ax = fig.add_subplot(grid[:, 0])
    ax.add_collection(PatchCollection([Circle(c, r) for c, r in zip(forest.centers_m, forest.radii_m)],
                                      facecolor="saddlebrown", edgecolor="none", alpha=0.8))
    ax.add_patch(Circle(world.goal_m, result.arrival_radius_m, fill=False, linestyle="--", color="green",
                        label=f"arrival radius {result.arrival_radius_m:.1f} m"))
    ax.plot(*world.goal_m, marker="*", markersize=18, color="green", linestyle="none", label="goal")
    drones, paths = [], []     # the drones' legend; every drone's path
    named = n <= LEGEND_MAX_DRONES
    for i in range(n):
        informed = bool(world.informed[i])
        line, = ax.plot(positions[:, i, 0], positions[:, i, 1], color=colours[i], linewidth=2.4 if informed else 1.0,
                        marker="*" if informed else "o", markevery=[0], markersize=11 if informed else 4,
                        markeredgecolor="black", markeredgewidth=0.6, label=_drone_label(result, i))
        paths.append(line)
        ax.plot(*positions[-1, i], marker="s", markersize=6, color=colours[i], linestyle="none",
                markerfacecolor=colours[i] if arrived[i] else "white", markeredgewidth=1.5)
        if named or informed:
            drones.append(line)
            ax.annotate(uav_name(i), positions[-1, i], xytext=(4, 4), textcoords="offset points", fontsize=7,
                        color="black", zorder=6, bbox=dict(boxstyle="round,pad=0.1", fc=colours[i], alpha=0.5, lw=0))
    if not named:
        others = np.flatnonzero(~np.asarray(world.informed, dtype=bool))
        line, = ax.plot([], [], color="grey", linewidth=1.0, label=_others_label(result, others))
        drones.append(line)
    ax.plot([], [], color="grey", linewidth=2.4, marker="*", markersize=10, markeredgecolor="black",
            label="informed drone (knows the goal), start ★")
    ax.plot([], [], color="grey", linewidth=1.0, marker="o", markersize=4, markeredgecolor="black",
            label="uninformed drone, start ●")
    ax.plot([], [], color="grey", marker="s", markersize=6, linestyle="none", label="end, arrived ■")
    ax.plot([], [], color="grey", marker="s", markersize=6, markerfacecolor="white", markeredgewidth=1.5,
            linestyle="none", label="end, not arrived □")
    for kind, label, marker, colour in (("uav_uav", "UAV–UAV", "x", "red"), ("uav_tree", "UAV–tree", "X", "magenta")):
        events = [e for e in result.outcome.collisions if e.kind == kind]
        if events:
            ax.plot(*np.array([e.position_m for e in events]).T, marker=marker, markersize=12, color=colour,
                    linestyle="none", markeredgewidth=2.5, label=f"collision {label} ({len(events)})")
        for k, e in enumerate(events):   # several drones may hit the same trunk: stack the times
            ax.annotate(f"{e.t_s:.1f} s", e.position_m, xytext=(8, 8 - 9 * k), textcoords="offset points",
                        fontsize=7, color=colour)
    if result.target_offsets_m is not None:
        _draw_following(ax, result, colours)
    low = np.minimum(0.0, positions.reshape(-1, 2).min(axis=0) - 1.0)     # the arena, or more if drones left it
    high = np.maximum(forest.size_m, positions.reshape(-1, 2).max(axis=0) + 1.0)
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    if np.any(low < 0) or np.any(high > forest.size_m):
        ax.add_patch(Rectangle((0, 0), *forest.size_m, fill=False, color="grey", linestyle=":", label="arena"))
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(_outcome_text(result), fontsize=10)
    symbols = [h for h in ax.get_legend_handles_labels()[0] if h not in drones and h not in paths]
    ax.add_artist(ax.legend(handles=drones, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                            title="drones (trunks: brown)", title_fontsize=8, borderaxespad=0))
    ax.legend(handles=symbols, loc="lower left", bbox_to_anchor=(1.01, 0.0), fontsize=8, borderaxespad=0)

    distance = np.linalg.norm(positions - world.goal_m, axis=2)
    ax_goal = fig.add_subplot(grid[0, 1])
    for i in range(n):
        ax_goal.plot(times, distance[:, i], color=colours[i], linewidth=2.0 if world.informed[i] else 0.8)
    ax_goal.axhline(result.arrival_radius_m, color="green", linestyle="--", linewidth=1, label="arrival radius")
    ax_goal.set_ylabel("distance to goal (m)")
    ax_goal.legend(fontsize=8)
    ax_goal.grid(alpha=0.3)

    ax_sep = fig.add_subplot(grid[1, 1], sharex=ax_goal)
    ax_sep.plot(times, separation_series(result.bodies_world_m), color="black", linewidth=1, label="min separation")
    ax_sep.axhline(2 * result.body_radius_m, color="red", linestyle="--", linewidth=1, label="bodies touch")
    for e in result.outcome.collisions:
        ax_sep.axvline(e.t_s, color="red" if e.kind == "uav_uav" else "magenta", alpha=0.5, linewidth=1)
    ax_sep.set_xlabel("time (s)")
    ax_sep.set_ylabel("min separation (m)")
    ax_sep.set_ylim(bottom=0)
    ax_sep.legend(fontsize=8)
    ax_sep.grid(alpha=0.3)
    return fig
