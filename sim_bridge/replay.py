"""`pacnav-sim replay FILE.mcap`: a recorded flight's inputs through a fresh pipeline.

Each drone's recorded inputs (own state, detection frames, the scan handed over, the step's clock) are
fed, step by step and in order, to a new `Pipeline` built from the config recorded in the file, or from
that config with the keys of `--config OTHER.toml` replaced. With the recorded config the pipeline is the
same function of the same inputs, so every command must come out bit-identical; anything else is a bug
(or a recording with dropped messages, which the report names). With another config the replay is
open-loop: it says what this drone would have commanded and whom it would have followed at each instant
of the recorded flight, not where it would have flown.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.recording import channels as ch
from drivers.recording.reading import Recording
from pacnav_onboard.config.schema import replace_from_mapping
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.pipeline import Pipeline

from .flight_recording import config_metadata, config_of


@dataclass(eq=False)
class DroneReplay:
    uav: str
    config: OnboardConfig
    times_s: list[float] = field(default_factory=list)
    recorded: list[np.ndarray] = field(default_factory=list)       # (vx, vy, vz, yaw) per step
    replayed: list[np.ndarray] = field(default_factory=list)
    recorded_targets: list[int | None] = field(default_factory=list)
    replayed_targets: list[int | None] = field(default_factory=list)
    missing_steps: int = 0          # gaps in the recorded step numbers: messages the recorder dropped

    @property
    def steps(self) -> int:
        return len(self.replayed)

    @property
    def identical(self) -> int:
        return sum(bool(np.array_equal(a, b)) for a, b in zip(self.recorded, self.replayed))

    def difference_m_s(self) -> np.ndarray:
        """Per step, the horizontal speed of (replayed − recorded command)."""
        if not self.replayed:
            return np.zeros(0)
        return np.linalg.norm(np.array(self.replayed)[:, :2] - np.array(self.recorded)[:, :2], axis=1)

    def target_differences(self) -> int:
        return sum(a != b for a, b in zip(self.recorded_targets, self.replayed_targets))

    @staticmethod
    def switches(targets: list[int | None]) -> int:
        held = [t for t in targets if t is not None]
        return sum(a != b for a, b in zip(held, held[1:]))


def _vector(command: dict) -> np.ndarray:
    c = ch.command_of(command)
    return np.append(c.velocity_enu_m_s, c.yaw_rad)


def replay_config(recording: Recording, uav: str, overrides: dict | None = None) -> OnboardConfig:
    """The config drone `uav` flew, with the keys of `overrides` (a parsed TOML file) replaced."""
    config = config_of(recording, uav)
    return replace_from_mapping(config, overrides) if overrides else config


def replay_drone(recording: Recording, uav: str, config: OnboardConfig, channels=None, submit=None) -> DroneReplay:
    """Replay drone `uav` with `config`. With `channels` (a `PipelineChannels`) and `submit` (a
    recorder's), the replayed steps are recorded too."""
    result = DroneReplay(uav, config)
    prefix = f"/{uav}/pipeline"
    scans = {d["seq"]: ch.scan_of(d) for d in (m.json() for m in recording.on(f"{prefix}/scan"))}
    commands = {d["step"]: d for d in (m.json() for m in recording.on(f"{prefix}/command"))}
    targets = {d["step"]: d["target_id"] for d in (m.json() for m in recording.on(f"{prefix}/diagnostics"))}
    pipeline = Pipeline(config)
    previous = -1
    for message in recording.on(f"{prefix}/input"):
        d = message.json()
        result.missing_steps += d["step"] - previous - 1
        previous = d["step"]
        own = ch.own_state_of(d["own_state"])
        frames = [ch.frame_of(f) for f in d["frames"]]
        scan = None if d["scan_seq"] is None else scans.get(d["scan_seq"])
        out = pipeline.step(own, frames, scan, d["now_s"])
        if channels is not None:
            submit(lambda now=d["now_s"], own=own, frames=frames, scan=scan, out=out,
                   h=(pipeline.histories.track_ids, pipeline.histories.positions()):
                   channels.step(now, own, frames, scan, out, h))
        recorded = commands.get(d["step"])
        if recorded is None:
            continue
        result.times_s.append(d["now_s"])
        result.recorded.append(_vector(recorded))
        result.replayed.append(np.append(out.command.velocity_enu_m_s, out.command.yaw_rad))
        result.recorded_targets.append(targets.get(d["step"]))
        result.replayed_targets.append(out.diagnostics.target_id)
    return result


def replay(recording: Recording, uavs: list[str], overrides: dict | None = None,
           out_path: Path | None = None) -> list[DroneReplay]:
    """Replay `uavs`; with `out_path`, the replayed flight (inputs and new outputs) is written there."""
    configs = {u: replay_config(recording, u, overrides) for u in uavs}
    if out_path is None:
        return [replay_drone(recording, u, configs[u]) for u in uavs]
    from drivers.recording.writer import McapSink, Recorder

    metadata = dict(config_metadata(u, c) for u, c in configs.items())
    metadata["pacnav.replay"] = {"source": str(recording.path), "overrides": json.dumps(overrides or {})}
    with Recorder([McapSink(out_path, metadata, fsync=False)], lossless=True) as recorder:
        return [replay_drone(recording, u, configs[u], ch.PipelineChannels(u), recorder.submit) for u in uavs]


def report(results: list[DroneReplay]) -> list[str]:
    lines = []
    for r in results:
        diff = r.difference_m_s()
        line = (f"{r.uav}: identical: {r.identical} of {r.steps} commands"
                + (f"; {r.missing_steps} recorded steps missing (dropped by the recorder)" if r.missing_steps else ""))
        if r.identical != r.steps:
            line += (f"; horizontal command differs by {diff.mean():.3f} m/s on average, at most {diff.max():.3f} m/s; "
                     f"target differs at {r.target_differences()} of {r.steps} steps; target switches "
                     f"{DroneReplay.switches(r.recorded_targets)} recorded, {DroneReplay.switches(r.replayed_targets)} "
                     "replayed")
        lines.append(line)
    total, same = sum(r.steps for r in results), sum(r.identical for r in results)
    lines.append(f"identical: {same} of {total} commands")
    return lines


def plot_replay(results: list[DroneReplay], path: Path) -> Path:
    """Per drone: the horizontal difference of the replayed command, and the target it chose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 7), sharex=True, constrained_layout=True)
    colours = plt.cm.turbo(np.linspace(0.05, 0.95, max(len(results), 1)))
    for r, colour in zip(results, colours):
        t = np.array(r.times_s)
        top.plot(t, r.difference_m_s(), color=colour, linewidth=1, label=r.uav)
        same = np.array([a == b for a, b in zip(r.recorded_targets, r.replayed_targets)], bool)
        # a replayed step with no target at all is drawn at 0, which no track id takes
        bottom.plot(t, np.where(same, np.nan, [0 if x is None else x for x in r.replayed_targets]), ".",
                    color=colour, markersize=2)
    top.set_title("replayed against recorded: horizontal command difference, and the target where it differs")
    top.set_ylabel("command difference (m/s)")
    top.legend(fontsize=7, ncol=4)
    top.grid(alpha=0.3)
    bottom.set_ylabel("replayed target id (0: none)")
    bottom.yaxis.get_major_locator().set_params(integer=True)
    bottom.set_xlabel("time (s)")
    bottom.grid(alpha=0.3)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
