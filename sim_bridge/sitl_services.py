"""The SITL's service processes: one unmodified `pacnav-onboard` per drone, started so that none
outlives the simulator (the kernel signals it when the simulator dies), stopped in order (SIGTERM, then
SIGKILL after a bound), every exit recorded."""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path


#: Runs in the child before it becomes pacnav-onboard: ask the kernel for SIGTERM when this simulator
#: dies (even by SIGKILL), so no service outlives it; then exec (same PID, same process).
_SHIM = """
import ctypes, os, signal, sys
try:
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
except (OSError, AttributeError):
    pass
if os.getppid() != int(sys.argv[1]):
    sys.exit(70)   # the simulator died before the request took effect
os.execv(sys.argv[2], sys.argv[2:])
"""


def service_command(config_path: Path, record: Path | None = None) -> list[str]:
    """The command line of one service: the installed console script next to this interpreter
    (with `--record FILE` when given)."""
    extra = [] if record is None else ["--record", str(record)]
    script = Path(sys.executable).with_name("pacnav-onboard")
    if not script.exists():
        found = shutil.which("pacnav-onboard")
        script = Path(found) if found else None
    if script is None:
        return [sys.executable, "-m", "pacnav_onboard.service.cli", "--config", str(config_path), *extra]
    return [str(script), "--config", str(config_path), *extra]


@dataclass
class ServiceProcess:
    uav: str
    config: Path
    log: Path
    process: asyncio.subprocess.Process
    started_s: float
    exit_code: int | None = None
    exited_early: bool = False
    terminated: bool = False
    killed: bool = False
    exit_after_sigterm_s: float | None = None
    killed_by_fault: bool = False     # a fault plan's SIGKILL (sim_bridge.faults): not a misbehaviour

    @property
    def pid(self) -> int:
        return self.process.pid

    def as_json(self) -> dict:
        return {"uav": self.uav, "pid": self.pid, "config": str(self.config), "log": str(self.log),
                "exit_code": self.exit_code, "exited_early": self.exited_early, "killed": self.killed,
                "exit_after_sigterm_s": self.exit_after_sigterm_s}


async def spawn_service(uav: str, config: Path, log_path: Path, record: Path | None = None) -> ServiceProcess:
    env = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
    command = service_command(config, record)
    with open(log_path, "wb") as log_file:
        process = await asyncio.create_subprocess_exec(
            sys.executable, "-c", _SHIM, str(os.getpid()), *command, stdin=asyncio.subprocess.DEVNULL,
            stdout=log_file, stderr=asyncio.subprocess.STDOUT, env=env,
            start_new_session=True)   # a terminal's Ctrl-C reaches the simulator, which stops them in order
    return ServiceProcess(uav, config, log_path, process, time.monotonic())


async def stop_services(services: list[ServiceProcess], timeout_s: float) -> None:
    """SIGTERM every running service, wait for all of them, SIGKILL the ones still there after
    `timeout_s`; records exit codes."""
    started = time.monotonic()
    for s in services:
        if s.process.returncode is None:
            s.terminated = True
            with contextlib.suppress(ProcessLookupError):
                s.process.send_signal(signal.SIGTERM)

    async def wait(s: ServiceProcess) -> None:
        try:
            await asyncio.wait_for(s.process.wait(), timeout=max(0.1, started + timeout_s - time.monotonic()))
            if s.terminated:
                s.exit_after_sigterm_s = round(time.monotonic() - started, 3)
        except TimeoutError:
            s.killed = True
            with contextlib.suppress(ProcessLookupError):
                s.process.kill()
            await s.process.wait()
        s.exit_code = s.process.returncode

    await asyncio.gather(*(wait(s) for s in services))


def kill_all_now(services: list[ServiceProcess]) -> None:
    """Last resort when the loop is going away: nothing may outlive the simulator."""
    for s in services:
        if s.process.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                s.process.kill()
