"""The fault plan of `pacnav-sim sitl --faults FILE.toml`: timed faults, validated with every error
named by its key path (the onboard config's `SettingsError`, so the command line reports it the same
way, exit 2). docs/faults.md lists the kinds and their keys.

    [[fault]]
    kind = "sensor_stall"      # what happens
    uav = "uav2"               # which drone ("all" = every drone)
    at_s = 10.0                # when, on the episode clock (0 = every drone airborne); clock = "world" for
    duration_s = 3.0           # how long                   # seconds after the world started
    channel = "scan"           # kind-specific keys
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pacnav_onboard.config.schema import SettingsError

#: keys every fault has: (type, default; None = required)
COMMON: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "kind": (str, None), "uav": (str, "all"), "at_s": ((int, float), None), "clock": (str, "episode"),
}

#: kind → its own keys: (type, default, (low, high) inclusive bounds or allowed strings); every kind
#: that lasts has duration_s. Probabilities are per datagram.
KINDS: dict[str, dict[str, tuple[type | tuple[type, ...], Any, Any]]] = {
    "mavlink_loss": {"duration_s": ((int, float), math.inf, (0.0, math.inf)),
                     "loss": ((int, float), 0.0, (0.0, 1.0)), "delay_s": ((int, float), 0.0, (0.0, 5.0)),
                     "jitter_s": ((int, float), 0.0, (0.0, 5.0)), "duplicate": ((int, float), 0.0, (0.0, 1.0)),
                     "reorder": ((int, float), 0.0, (0.0, 1.0)),
                     "direction": (str, "both", ("both", "to_vehicle", "to_service"))},
    "mavlink_blackout": {"duration_s": ((int, float), None, (0.0, math.inf)),
                         "direction": (str, "both", ("both", "to_vehicle", "to_service"))},
    "sensor_stall": {"duration_s": ((int, float), None, (0.0, math.inf)),
                     "channel": (str, "both", ("both", "scan", "detections"))},
    "sensor_delay": {"duration_s": ((int, float), None, (0.0, math.inf)),
                     "channel": (str, "both", ("both", "scan", "detections")),
                     "delay_s": ((int, float), None, (0.0, 30.0))},
    "sensor_burst": {"duration_s": ((int, float), None, (0.0, math.inf)),
                     "channel": (str, "both", ("both", "scan", "detections")),
                     "burst_s": ((int, float), None, (0.01, 30.0))},
    "sensor_clock_offset": {"duration_s": ((int, float), None, (0.0, math.inf)),
                            "channel": (str, "both", ("both", "scan", "detections")),
                            "offset_s": ((int, float), None, (-3600.0, 3600.0))},
    "service_kill": {"restart_after_s": ((int, float), 1.0, (0.0, 600.0))},
    "autopilot_reboot": {"gap_s": ((int, float), 2.0, (0.0, 600.0))},
    "zenoh_restart": {"gap_s": ((int, float), 1.0, (0.0, 600.0))},
    "cpu_starvation": {"duration_s": ((int, float), None, (0.0, math.inf)),
                       "processes": (int, 4, (1, 64))},
    "junk": {"duration_s": ((int, float), math.inf, (0.0, math.inf)),
             "rate_hz": ((int, float), 50.0, (0.1, 1000.0))},
    "foreign_commands": {"duration_s": ((int, float), math.inf, (0.0, math.inf)),
                         "rate_hz": ((int, float), 5.0, (0.1, 1000.0))},
}

CLOCKS = ("episode", "world")


@dataclass(frozen=True)
class Fault:
    """One timed fault; `params` holds its kind's keys (defaults filled in)."""

    index: int
    kind: str
    uav: str
    at_s: float
    clock: str = "episode"
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """How long the fault lasts (a kill, reboot or restart lasts its gap)."""
        p = self.params
        return float(p.get("duration_s", p.get("gap_s", p.get("restart_after_s", 0.0))))

    @property
    def name(self) -> str:
        return f"{self.index}:{self.kind}@{self.uav}"

    def targets(self, uavs: list[str]) -> list[int]:
        """Indices of the drones it affects."""
        return list(range(len(uavs))) if self.uav == "all" else [uavs.index(self.uav)]


@dataclass(frozen=True)
class FaultPlan:
    faults: tuple[Fault, ...] = ()
    seed: int = 0

    def of_kind(self, *kinds: str) -> list[Fault]:
        return [f for f in self.faults if f.kind in kinds]


def _check(value: Any, key: str, spec: tuple, errors: list[str]) -> Any:
    tp, _, allowed = spec
    if isinstance(value, bool) or not isinstance(value, tp):
        names = {int: "an integer", str: "a string"}.get(tp, "a number")
        errors.append(f"{key}: expected {names}, got {value!r}")
        return None
    if isinstance(allowed, tuple) and allowed and isinstance(allowed[0], str):
        if value not in allowed:
            errors.append(f"{key}: must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    elif allowed is not None:
        low, high = allowed
        if not (low <= value <= high) or (isinstance(value, float) and math.isnan(value)):
            errors.append(f"{key}: must be in [{low}, {high}], got {value!r}")
    return float(value) if tp == (int, float) else value


def _unknown(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key.rpartition(".")[2], known, n=1)
    return f"{key}: unknown key" + (f" (did you mean {close[0]!r}?)" if close else "")


def parse_plan(data: dict, uavs: list[str] | None = None, source: str = "") -> FaultPlan:
    """Validate a parsed plan; `uavs` (the scenario's drones) checks the `uav` keys."""
    errors: list[str] = []
    for key in data:
        if key not in ("fault", "seed"):
            errors.append(_unknown(key, ["fault", "seed"]))
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        errors.append(f"seed: expected an integer >= 0, got {seed!r}")
    entries = data.get("fault", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        errors.append("fault: expected an array of tables ([[fault]])")
        entries = []
    faults = []
    for n, entry in enumerate(entries):
        at = f"fault[{n}]"
        kind = entry.get("kind")
        if kind not in KINDS:
            close = difflib.get_close_matches(str(kind), list(KINDS), n=1)
            errors.append(f"{at}.kind: " + ("missing" if kind is None else f"unknown kind {kind!r}")
                          + (f" (did you mean {close[0]!r}?)" if close else f"; one of {', '.join(KINDS)}"))
            continue
        specs = {**{k: (t, d, None) for k, (t, d) in COMMON.items()}, **KINDS[kind]}
        values: dict[str, Any] = {}
        for key, value in entry.items():
            if key not in specs:
                errors.append(_unknown(f"{at}.{key}", list(specs)))
            else:
                values[key] = _check(value, f"{at}.{key}", specs[key], errors)
        for key, (_, default, _) in specs.items():
            if key not in entry:
                if default is None:
                    errors.append(f"{at}.{key}: missing (required for kind {kind!r})")
                values[key] = default
        if values["clock"] not in CLOCKS:
            errors.append(f"{at}.clock: must be one of {', '.join(map(repr, CLOCKS))}, got {values['clock']!r}")
        if isinstance(values["at_s"], float) and not values["at_s"] >= 0:
            errors.append(f"{at}.at_s: must be >= 0, got {values['at_s']!r}")
        if uavs is not None and values["uav"] not in (*uavs, "all"):
            errors.append(f"{at}.uav: no drone {values['uav']!r} in this scenario ({', '.join(uavs)} or 'all')")
        if kind == "mavlink_loss" and values["jitter_s"] and values["jitter_s"] > values["delay_s"]:
            errors.append(f"{at}.jitter_s: must be <= delay_s (a datagram cannot arrive before it was sent)")
        params = {k: v for k, v in values.items() if k not in COMMON}
        faults.append(Fault(n, kind, values["uav"], values["at_s"], values["clock"], params))
    if errors:
        raise SettingsError(errors, source)
    return FaultPlan(tuple(faults), seed)


def load_plan(path: str | Path, uavs: list[str] | None = None) -> FaultPlan:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SettingsError([f"file not found: {path}"], str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError([f"not valid TOML: {exc}"], str(path)) from None
    return parse_plan(data, uavs, str(path))
