"""`pacnav-sim sitl`: the simulator's MAVLink side for the full stack. One emulated autopilot per drone
of the scenario, on PX4 SITL's ports, so unmodified onboard services (or MAVSDK, MAVProxy, QGC) fly
them; runs until interrupted.

Vehicle k (0-based) is MAVLink system k+1, binds UDP 14580+k and sends to 127.0.0.1:14540+k, where
the service for drone k listens (`autopilot.connection = "udpin:0.0.0.0:14540+k"`); it also answers
whoever talks to it. The endpoints are written to `OUT/sitl_endpoints.json`.
"""

from __future__ import annotations

import asyncio
import json
import logging
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.autopilot import Flavour

from .vehicle_emulator import EmulatorServer, VehicleEmulator, sitl_endpoint

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SitlVehicle:
    instance: int
    system_id: int
    start_world_m: tuple[float, float, float]
    yaw_rad: float


def load_vehicles(scenario_path: str | Path) -> list[SitlVehicle]:
    """The drones of a scenario, on the ground at their start points, facing as the scenario says.
    The one place that reads the world, so the SITL lays vehicles out as the in-process simulator does."""
    from .scenario import load_scenario
    from .world import make_world

    scenario = load_scenario(scenario_path)
    world = make_world(scenario, np.random.default_rng(scenario.seed))
    return [SitlVehicle(k, k + 1, (float(x), float(y), 0.0), world.start_yaw_rad)
            for k, (x, y) in enumerate(world.start_positions_m)]


def run_sitl(scenario_path: str | Path, spawn: bool = False, out_dir: str | Path | None = None, *,
             flavour: Flavour = Flavour.PX4, target_host: str = "127.0.0.1", target_port_base: int = 14540,
             bind_port_base: int = 14580, rate_hz: float = 50.0) -> int:
    """Run the emulated autopilots until SIGINT/SIGTERM; returns the exit code."""
    if spawn:
        raise NotImplementedError("--spawn (one pacnav-onboard per drone) is not implemented yet")
    vehicles = load_vehicles(scenario_path)
    now_s = time.monotonic()
    emulators = [VehicleEmulator(v.system_id, flavour, now_s=now_s, start_world_m=v.start_world_m, yaw_rad=v.yaw_rad)
                 for v in vehicles]
    endpoints = [sitl_endpoint(v.instance, target_host=target_host, target_port_base=target_port_base,
                               bind_port_base=bind_port_base) for v in vehicles]
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "sitl_endpoints.json").write_text(json.dumps([
            {"system_id": v.system_id, "flavour": flavour.value, "vehicle_port": e.bind_port,
             "service_connection": f"udpin:0.0.0.0:{e.target[1]}", "start_world_m": v.start_world_m}
            for v, e in zip(vehicles, endpoints)], indent=2) + "\n")
    for v, e in zip(vehicles, endpoints):
        log.info("vehicle %d (%s, system %d) on udp %s:%d -> %s:%d", v.instance, flavour.value, v.system_id,
                 e.bind_host, e.bind_port, *e.target)
    asyncio.run(_serve(emulators, endpoints, rate_hz))
    return 0


async def _serve(emulators, endpoints, rate_hz: float) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with EmulatorServer(emulators, endpoints, rate_hz=rate_hz) as server, asyncio.TaskGroup() as tasks:
        ticker = tasks.create_task(server.run(), name="sitl-tick")
        await stop.wait()
        ticker.cancel()
