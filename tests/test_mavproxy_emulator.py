"""MAVProxy (a ground station written independently of this project) accepts the vehicle emulator: it
detects the vehicle from its heartbeat, reads mode, parameters and position, and changes the mode.

MAVProxy runs as a subprocess fed commands on stdin (no terminal, no pexpect); its `--non-interactive`
mode reads no commands at all, and `--cmd` runs before the vehicle is detected."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drivers.autopilot import Flavour, Mode

from tests.mavlink_support import emulator_thread, free_udp_port

pytestmark = pytest.mark.timeout(60)

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


class MavProxy:
    """A MAVProxy process and everything it printed."""

    def __init__(self, port: int, cwd: Path) -> None:
        self.lines: list[str] = []
        self._process = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--no-state",
             "--default-modules=mode,param,cmdlong,misc,arm"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=cwd, text=True,
            bufsize=1, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self._process.stdout is not None
        for line in self._process.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, command: str) -> None:
        assert self._process.stdin is not None
        self._process.stdin.write(command + "\n")
        self._process.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 10.0) -> re.Match:
        deadline_s = time.monotonic() + timeout_s
        while time.monotonic() < deadline_s:
            for line in list(self.lines):
                if match := re.search(pattern, line):
                    return match
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed /{pattern}/; it printed:\n" + "\n".join(self.lines[-40:]))

    def close(self) -> None:
        if self._process.stdin is not None:
            self._process.stdin.close()            # EOF ends its input loop
        try:
            self._process.wait(5.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait(5.0)


def wait_mode(thread, mode: Mode, timeout_s: float = 5.0) -> None:
    deadline_s = time.monotonic() + timeout_s
    while thread.snapshot().mode is not mode:
        assert time.monotonic() < deadline_s, f"vehicle never reached {mode}"
        time.sleep(0.05)


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_mavproxy_reads_heartbeat_mode_position_and_changes_mode(flavour, tmp_path):
    port = free_udp_port()
    with emulator_thread(flavour, port, system_id=1) as thread:
        proxy = MavProxy(port, tmp_path)
        try:
            proxy.expect(r"online system 1")
            proxy.expect(r"Mode LOITER" if flavour is Flavour.PX4 else r"Mode STABILIZE")
            proxy.expect(r"Received \d+ parameters")
            proxy.send("status HEARTBEAT")
            autopilot = 12 if flavour is Flavour.PX4 else 3
            proxy.expect(rf"HEARTBEAT {{type : 2, autopilot : {autopilot},")
            proxy.send("status LOCAL_POSITION_NED")
            proxy.expect(r"LOCAL_POSITION_NED {time_boot_ms : \d+, x : 0\.0, y : 0\.0, z : 0\.0")
            proxy.send("param show COM_OF_LOSS_T" if flavour is Flavour.PX4 else "param show GUID_TIMEOUT")
            proxy.expect(r"COM_OF_LOSS_T\s+1\.0" if flavour is Flavour.PX4 else r"GUID_TIMEOUT\s+3\.0")
            if flavour is Flavour.PX4:
                # MAVProxy 1.8's `mode NAME` hands PX4's (base, main, sub) tuple to COMMAND_LONG and fails;
                # a DO_SET_MODE with PX4's main/sub numbers is what it would have sent.
                proxy.send("long DO_SET_MODE 1 3 0")          # position mode
                proxy.expect(r"Mode POSCTL")
                wait_mode(thread, Mode.MANUAL)
            else:
                proxy.send("mode GUIDED")
                proxy.expect(r"Mode GUIDED")
                wait_mode(thread, Mode.OFFBOARD)
                proxy.send("mode LAND")
                proxy.expect(r"Mode LAND")
                wait_mode(thread, Mode.LAND)
            assert thread.snapshot().mode_commands_received >= 1
        finally:
            proxy.close()


def wait_for(thread, predicate, timeout_s: float, what: str):
    deadline_s = time.monotonic() + timeout_s
    while not predicate(snapshot := thread.snapshot()):
        assert time.monotonic() < deadline_s, f"{what} never happened; events: {snapshot.events}"
        time.sleep(0.05)
    return snapshot


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_mavproxy_takeoff_3_climbs_and_stays_armed(flavour, tmp_path):
    """MAVProxy's `takeoff 3` puts 3 in NAV_TAKEOFF's param7: PX4 reads it as AMSL, far below home, and
    raises it to MIS_TAKEOFF_ALT (2.5 m) with a STATUSTEXT; ArduPilot reads 3 m above home."""
    port = free_udp_port()
    with emulator_thread(flavour, port, system_id=1, parameters={"COM_DISARM_PRFLT": 3.0}
                         if flavour is Flavour.PX4 else {"DISARM_DELAY": 3}) as thread:
        proxy = MavProxy(port, tmp_path)
        try:
            proxy.expect(r"online system 1")
            if flavour is Flavour.ARDUPILOT:
                proxy.send("mode GUIDED")
                wait_mode(thread, Mode.OFFBOARD)
            proxy.send("arm throttle")
            wait_for(thread, lambda s: s.armed, 5.0, "arming")
            proxy.send("takeoff 3")
            height_m = 2.5 if flavour is Flavour.PX4 else 3.0
            if flavour is Flavour.PX4:
                proxy.expect(r"Using minimum takeoff altitude: 2\.50 m")
            done = wait_for(thread, lambda s: "take-off complete" in [t for _, t in s.events], 10.0, "take-off")
            assert done.position_enu_m[2] == pytest.approx(height_m, abs=0.15)
            time.sleep(3.5)                                     # longer than the auto-disarm delay on the ground
            after = thread.snapshot()
            assert after.armed and after.position_enu_m[2] == pytest.approx(height_m, abs=0.15)
            assert after.mode is (Mode.HOLD if flavour is Flavour.PX4 else Mode.OFFBOARD)
        finally:
            proxy.close()
