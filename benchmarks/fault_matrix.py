"""The fault matrix: the full stack (`pacnav-sim sitl --spawn --faults`) flies each fault plan of
benchmarks/faults/ on the 4-drone small forest (90 s to arrive, as tests/test_sitl_e2e.py gives it) and
prints one row per fault and affected drone: the reaction and its time, the time flown on stale input
(against its bound plus one control tick), when it flew again, the swarm's outcome, collisions, the
dropped input count of the run, and the drone's inputs sent (junk, foreign commands) and rejected (by
its service, by its autopilot).
The plans in SIGNED fly with --mavlink-signing. Each run's outputs stay in --out/<fault>/.

    .venv/bin/python benchmarks/fault_matrix.py [--faults NAME ...] [--out DIR] [--reuse]

The done-when of docs/faults.md: in every fault each affected drone flies on stale input no longer than
one control tick (1 / planner.rate_hz) after the staleness threshold, each time its input goes stale
(the longest uninterrupted stretch; the sum over the run is shown too), with 0 collisions. The reaction is
measured at the vehicle at the world loop's rate (50 Hz), so one world tick (0.02 s) of resolution is
added to the bound.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLANS = ROOT / "benchmarks" / "faults"
SMALL = ROOT / "config" / "scenarios" / "small.toml"
CONTROL_TICK_S = 0.05
WORLD_TICK_S = 0.02
#: plans flown with --mavlink-signing (the attack only signing answers)
SIGNED = {"foreign_commands"}


def scenario(tmp: Path) -> Path:
    text, n = re.subn(r"(?m)^timeout_s = [0-9.]+", "timeout_s = 90.0", SMALL.read_text())
    assert n == 1
    path = tmp / "small-90s.toml"
    path.write_text(text)
    return path


def fly(name: str, out: Path, scenario_path: Path) -> dict:
    run_dir = out / name
    started = time.monotonic()
    for _ in range(3):   # another SITL on the machine may take the Zenoh port between the check and the bind
        proc = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "sitl", "--scenario", str(scenario_path),
                               "--spawn", "--out", str(run_dir), "--force", "--faults", str(PLANS / f"{name}.toml"),
                               *(["--mavlink-signing"] if name in SIGNED else [])], cwd=ROOT,
                              capture_output=True, text=True, timeout=900)
        (run_dir / "stdout.txt").write_text(proc.stdout + proc.stderr)
        if "Address already in use" not in proc.stderr:
            break
    print(f"  {name}: exit {proc.returncode} in {time.monotonic() - started:.0f} s", file=sys.stderr, flush=True)
    return {"exit": proc.returncode}


def _sum(counters: dict, prefixes: tuple[str, ...]) -> int:
    return sum(v for k, v in counters.items() if k.startswith(prefixes) and not k.startswith("overload.max"))


def _link_losses(run_dir: Path, uav: str) -> int:
    return sum(p.read_text().count("autopilot link lost") for p in run_dir.glob(f"{uav}*.log"))


def rows(name: str, run_dir: Path) -> list[dict]:
    metrics = json.loads((run_dir / "metrics.json").read_text())
    sitl = json.loads((run_dir / "sitl.json").read_text())
    faults = metrics["faults"]
    counters = sitl["telemetry"]["last_counters"]
    outcome = ("success" if metrics["success_rate"] == 1.0 else
               "failed: " + ", ".join(k for k, v in metrics["failures"].items() if v))
    collisions = metrics["collisions"]["uav_uav"] + metrics["collisions"]["uav_tree"]
    proxy_dropped = sum(c.get("dropped_loss", 0) + c.get("dropped_blackout", 0)
                        for p in faults["mavlink_proxy"].values() for c in p.values())
    sent = {}   # drone -> inputs the junk and foreign-command senders sent it
    for event in faults["events"]:
        for uav, counts in event.get("sent", {}).items():
            sent[uav] = sent.get(uav, 0) + sum(counts.values())
    autopilot_rejected = {u: sum(c.values()) for u, c in faults.get("autopilot_rejected", {}).items()}
    rejected = {u: _sum(c, ("rejected.", "tracker.rejected.", "autopilot.packets_rejected"))
                for u, c in counters.items()}
    common = {"fault": name + (" (signed)" if name in SIGNED else ""), "outcome": outcome,
              "collisions": collisions, "exit_ok": sitl["ok"], "behind_s": sitl["world_loop"]["truncated_s"],
              "dropped": proxy_dropped + sum(faults["sensor_filter"].get(k, 0) for k in faults["sensor_filter"]
                                             if k.endswith("stalled"))
              + sum(_sum(c, ("detections.dropped",)) for c in counters.values()),
              "junk_sent": sum(sent.values()), "rejected": sum(rejected.values()),
              "autopilot_rejected": sum(autopilot_rejected.values()),
              "limited": sum(c.get("overload.limited_ticks", 0) for c in counters.values())}
    out = []
    whole_run = set()   # drones with a row for a fault that lasts the whole run (one row each)
    scan_bound, setpoint_bound = faults["scan_bound_s"], faults["setpoint_bound_s"]
    events = faults["events"] or [{"drones": [{"uav": u} for u in faults["stale_scan_flight_s"]], "kind": "none"}]
    for event in events:
        if event.get("started_at_world_s") is None and "drones" not in event:   # the episode never got there
            out.append({**common, "uav": event["uav"], "stopped_by": "fault never started", "time_to_stop_s": None,
                        "resumed_after_s": None, "stale_scan_s": 0.0, "stale_setpoint_s": 0.0,
                        "longest_stale_scan_s": 0.0, "longest_stale_setpoint_s": 0.0, "within_bound": True,
                        "bounds": ""})
        for d in event.get("drones", []):
            uav = d["uav"]
            if event["kind"] in ("mavlink_loss", "junk"):   # the whole run: the reaction is how often the link broke
                if uav in whole_run:
                    continue
                whole_run.add(uav)
                d = {**d, "stopped_by": f"{_link_losses(run_dir, uav)} link losses", "time_to_stop_s": None,
                     "resumed_after_s": None}
            elif event["kind"] == "foreign_commands":   # the whole episode: what the autopilot refused of it
                d = {**d, "stopped_by": f"refused {autopilot_rejected.get(uav, 0)} of {sent.get(uav, 0)}",
                     "time_to_stop_s": None, "resumed_after_s": None}
            # the bound is on each uninterrupted stretch (runs before the stretches were kept: the sum)
            longest = [faults.get(f"longest_{key}", faults[key])[uav]
                       for key in ("stale_scan_flight_s", "stale_setpoint_flight_s")]
            stale = max(longest)
            out.append({**common, "junk_sent": sent.get(uav, 0), "rejected": rejected.get(uav, 0),
                        "autopilot_rejected": autopilot_rejected.get(uav, 0), "uav": uav,
                        "stopped_by": d.get("stopped_by"),
                        "time_to_stop_s": d.get("time_to_stop_s"), "resumed_after_s": d.get("resumed_after_s"),
                        "stale_scan_s": faults["stale_scan_flight_s"][uav],
                        "stale_setpoint_s": faults["stale_setpoint_flight_s"][uav],
                        "longest_stale_scan_s": longest[0], "longest_stale_setpoint_s": longest[1],
                        "within_bound": stale <= CONTROL_TICK_S + WORLD_TICK_S + 1e-9,
                        "bounds": f"scan {scan_bound:g} s, setpoints {setpoint_bound:g} s"})
    return out


def _fmt(value, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def table(all_rows: list[dict]) -> str:
    lines = ["| fault | drone | reaction | time to stop | stale flight, longest (all): scan / setpoints | within bound | "
             "flew again after | swarm outcome | collisions | dropped | sent to the drone | rejected (service / autopilot) | "
             "speed-capped ticks | world behind | exits |",
             "|---|---|---|---:|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in all_rows:
        lines.append(
            f"| {r['fault']} | {r['uav']} | {r['stopped_by'] or '-'} | {_fmt(r['time_to_stop_s'])} s | "
            f"{r['longest_stale_scan_s']:.2f} ({r['stale_scan_s']:.2f}) / {r['longest_stale_setpoint_s']:.2f} "
            f"({r['stale_setpoint_s']:.2f}) s | {'yes' if r['within_bound'] else 'NO'} | "
            f"{_fmt(r['resumed_after_s'], '.1f')} s | {r['outcome']} | {r['collisions']} | {r['dropped']} | "
            f"{r['junk_sent']} | {r['rejected']} / {r['autopilot_rejected']} | {r['limited']} | {r['behind_s']:.1f} s | {'clean' if r['exit_ok'] else 'PROBLEM'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--faults", nargs="+", default=sorted(p.stem for p in PLANS.glob("*.toml")),
                        help="plan names in benchmarks/faults/ (default: all)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "fault_matrix")
    parser.add_argument("--reuse", action="store_true", help="report runs already in --out instead of flying them")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = scenario(args.out)
    all_rows = []
    for name in args.faults:
        if not (args.reuse and (args.out / name / "metrics.json").exists()):
            fly(name, args.out, path)
        if (args.out / name / "metrics.json").exists():
            all_rows += rows(name, args.out / name)
        else:
            print(f"  {name}: no metrics.json (see {args.out / name / 'stdout.txt'})", file=sys.stderr)
    print(table(all_rows))
    (args.out / "matrix.json").write_text(json.dumps(all_rows, indent=2) + "\n")
    bad = [r for r in all_rows if not r["within_bound"] or r["collisions"]]
    print(f"\n{len(all_rows)} rows; {len(bad)} beyond the stale-flight bound or with a collision")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
