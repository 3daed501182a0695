"""End to end under faults: `pacnav-sim sitl --spawn --faults` on the 4-drone small forest with 10 % of
every drone's MAVLink datagrams lost, uav2's scans stalled for 3 s and uav3's service killed and
restarted. The stalled drone stops within a control tick of the scan's staleness bound, the autopilot
holds the orphaned one, nobody collides and every process exits cleanly. Bounds are generous: the
machine running the suite may be loaded."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_sitl_e2e import _small_with_more_time

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(420)

PLAN = """
seed = 1
[[fault]]
kind = "mavlink_loss"
clock = "world"
at_s = 0.0
loss = 0.1

[[fault]]
kind = "sensor_stall"
uav = "uav2"
at_s = 5.0
duration_s = 3.0
channel = "scan"

[[fault]]
kind = "service_kill"
uav = "uav3"
at_s = 8.0
"""


def test_a_fault_plan_is_applied_and_each_drone_reacts_within_its_bound(tmp_path):
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    out = tmp_path / "sitl"
    proc = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "sitl", "--scenario", str(_small_with_more_time(tmp_path)),
                           "--spawn", "--out", str(out), "--faults", str(plan)], cwd=ROOT, capture_output=True, text=True,
                          timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["collisions"] == {"uav_uav": 0, "uav_tree": 0}
    faults = metrics["faults"]
    events = {e["kind"]: e for e in faults["events"]}
    stall = events["sensor_stall"]["drones"][0]
    assert stall["uav"] == "uav2" and stall["stopped_by"] == "zero velocity"
    assert stall["time_to_stop_s"] <= 0.5 + 0.25
    assert faults["stale_scan_flight_s"]["uav2"] <= 0.2
    kill = events["service_kill"]["drones"][0]
    assert kill["stopped_by"] == "autopilot hold" and kill["time_to_stop_s"] <= 1.5
    assert events["service_kill"]["killed"][0]["exit_code"] == -9 and faults["service_restarts"] == 1
    lost = faults["mavlink_proxy"]["uav1"]["to_service"]
    assert 0.05 < lost["dropped_loss"] / lost["datagrams"] < 0.15
    assert max(faults["stale_setpoint_flight_s"].values()) <= 0.2
    sitl = json.loads((out / "sitl.json").read_text())
    assert sitl["ok"], sitl["problems"]
