"""`pacnav-sim sitl`: the full stack in real time. The simulated world with one emulated autopilot per
drone (`sim_bridge.emulator`, PX4 by default) and the drones' sensors on Zenoh; with `--spawn`, one
unmodified `pacnav-onboard` process per drone flies its vehicle. This module is the episode: it starts
the world loop and the services, supervises them and writes the outcome; `sitl_config` lays out the
world, the ports and the service configs, `sitl_services` starts and stops the service processes,
`sitl_swarm` is the world loop itself.

    pacnav-sim sitl --scenario FILE [--spawn] [--out DIR] [--record DIR] [--foxglove [HOST:PORT]]

Processes and ports (all on 127.0.0.1):
- this process: the world loop (`sitl_swarm.SwarmWorld`, `rate_hz`), the MAVLink vehicles and one Zenoh
  session. Vehicle k (0-based) is MAVLink system k+1, binds UDP 14580+k and sends to 14540+k (PX4 SITL's
  convention). The Zenoh session (peer mode, no multicast scouting) listens on tcp/127.0.0.1:7447 and
  publishes drone k's detections and scans on `pacnav/uav<k+1>/detections|scan`; it also watches every
  `pacnav/*/telemetry`.
- with `--spawn`, `pacnav-onboard --config DIR/uav<k+1>.toml` per drone: autopilot `udpin:127.0.0.1:14540+k`,
  system id k+1, Zenoh peer connecting to the simulator's endpoint (so the N+1 sessions meet there),
  `service.auto_takeoff = true` (arm, take off, offboard by itself), the scenario's [planner] overrides,
  take-off height = planner.altitude_m, and `mission.goal_enu_m` (in the drone's own local frame, origin
  at its start point) only on the informed drones. Its output goes to DIR/uav<k+1>.log. When a
  conventional port is taken (another SITL running), free ports are used instead and written into the
  configs and DIR/sitl_endpoints.json.

Timing: drones start on the ground at their start points. The episode clock starts when every drone has
been airborne at its take-off height; `run.timeout_s` counts from there, so times to goal compare with
`pacnav-sim run` (whose drones start in the air). Take-off must complete within `startup_timeout_s` of
the world starting. The episode ends when every drone is within the arrival radius, or at the timeout.
Then every service gets SIGTERM (the world keeps flying while they hold and exit), is killed if it has
not exited after `stop_timeout_s`, and DIR gets `metrics.json` (the `pacnav-sim run` metrics of one run),
`run.png`, `sitl.json` (processes, exit codes, take-off times, world-loop health) and `pids.json`.

Exit status: 0 when every process behaved (whatever the mission's outcome: see metrics.json), 1 when a
service exited early, exited non-zero, had to be killed, or the swarm never got airborne; 128 + signal
when SIGINT/SIGTERM cut the episode short (the services are still stopped in order and the outputs
written). Without `--spawn`, the world runs until SIGINT/SIGTERM (exit 0) for services started by hand
from the generated configs.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.autopilot import Flavour
from drivers.payloads import Reject
from pacnav_onboard.core.pipeline import warm_up
from pacnav_onboard.config.settings import OnboardConfig

from .emulator.udp import EmulatorServer, EndpointConfig, sitl_endpoint
from .emulator.vehicle import VehicleEmulator
from .kernels import announced
from .sitl_config import (
    ZENOH_PORT, SitlPorts, SitlVehicle, choose_ports, load_world, uav_name, vehicles_of, write_service_configs,
)
from .sitl_services import ServiceProcess, kill_all_now, spawn_service, stop_services

STARTUP_TIMEOUT_S = 90.0     # world start → every drone airborne (process start, link, arm, take-off)
STOP_TIMEOUT_S = 10.0        # SIGTERM → exit, before SIGKILL (the service itself needs < 2 s)
PROGRESS_EVERY_S = 10.0      # a progress line per this much episode time


@dataclass
class _Run:
    scenario: object
    world: object
    ports: SitlPorts
    flavour: Flavour
    out: Path
    spawn: bool
    rate_hz: float
    startup_timeout_s: float
    stop_timeout_s: float
    sensor_rngs: list
    base_config: OnboardConfig | None
    scenario_path: Path
    mavlink_signing: bool = False
    faults: object | None = None          # sim_bridge.faults.plan.FaultPlan
    record_dir: Path | None = None
    foxglove: str | None = None
    started_wall_s: float = dataclasses.field(default_factory=time.perf_counter)
    interrupted: str | None = None
    problems: list[str] = dataclasses.field(default_factory=list)


def run_sitl(scenario_path: str | Path, spawn: bool = False, out_dir: str | Path | None = None, *,
             flavour: Flavour = Flavour.PX4, target_host: str = "127.0.0.1", target_port_base: int = 14540,
             bind_port_base: int = 14580, rate_hz: float = 50.0, zenoh_port: int = ZENOH_PORT,
             startup_timeout_s: float = STARTUP_TIMEOUT_S, stop_timeout_s: float = STOP_TIMEOUT_S,
             config: OnboardConfig | None = None, seed: int | None = None, mavlink_signing: bool = False,
             faults=None, record_dir: str | Path | None = None, foxglove: str | None = None) -> int:
    """Run the full stack (see the module docstring); returns the exit code. `config` is the onboard
    config every service starts from (default: the built-in one); `seed` overrides the scenario's.
    `mavlink_signing`: one fresh key per vehicle (DIR/uavN.key, mode 600), provisioned in its emulator
    by SETUP_SIGNING with signing required (PX4 MAV_SIGN_CFG = 2), and named in its service's config.
    `faults` is a `sim_bridge.faults.plan.FaultPlan` to apply (docs/faults.md). `record_dir` records the
    world (world.mcap) and each service (uavN.mcap); `foxglove` (HOST:PORT) serves the swarm live
    (`sitl_view`)."""
    scenario, world, sensor_rngs = load_world(scenario_path, seed)
    n = scenario.swarm.count
    out = Path(out_dir if out_dir is not None else "out/sitl")
    out.mkdir(parents=True, exist_ok=True)
    wanted = SitlPorts(n, target_port_base, bind_port_base, zenoh_port, target_host)
    if wanted.overlaps():
        raise ValueError(f"{n} vehicles: ports {target_port_base}+k and {bind_port_base}+k overlap")
    ports = choose_ports(wanted, spawn=spawn)
    if ports != wanted:
        print(f"sitl: conventional ports in use; vehicles on udp {ports.bind_base}+k -> {ports.target_base}+k, "
              f"zenoh {ports.zenoh_endpoint}", flush=True)
    if scenario.controller.name not in (None, "pacnav"):
        print(f"sitl: the services fly PACNav; the scenario's controller {scenario.controller.name!r} "
              "applies to pacnav-sim run/batch only", flush=True)
    if spawn:
        # Compile the pipeline's kernels once here, into the cache the services load, rather than in
        # every service at once against the start-up bound (a machine's first run compiles for ~15 s).
        started = time.monotonic()
        with announced():
            warm_up(config or OnboardConfig())
        print(f"sitl: pipeline kernels ready in {time.monotonic() - started:.1f} s", flush=True)
    run = _Run(scenario, world, ports, flavour, out, spawn, rate_hz, startup_timeout_s, stop_timeout_s,
               sensor_rngs, config, Path(scenario_path), mavlink_signing, faults,
               None if record_dir is None else Path(record_dir).resolve(), foxglove)
    return asyncio.run(_main(run))


def _write_endpoints(run: _Run, vehicles: list[SitlVehicle], endpoints: list[EndpointConfig]) -> None:
    (run.out / "sitl_endpoints.json").write_text(json.dumps([
        {"system_id": v.system_id, "uav": uav_name(v.instance), "flavour": run.flavour.value,
         "vehicle_port": e.bind_port, "service_connection": run.ports.service_connection(v.instance),
         "zenoh": run.ports.zenoh_endpoint, "start_world_m": v.start_world_m}
        for v, e in zip(vehicles, endpoints)], indent=2) + "\n")


def _provision_signing(run: _Run, emulators: list[VehicleEmulator], now_s: float) -> list[str]:
    """A fresh key per vehicle, written for its service and given to its emulator as a ground station
    would, with SETUP_SIGNING; unsigned frames are refused from then on."""
    import secrets

    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from drivers.mavlink_signing import now_ticks, write_key

    paths = []
    for emulator in emulators:
        key, path = secrets.token_bytes(32), run.out / f"{uav_name(emulator.system_id - 1)}.key"
        write_key(path, key)
        if run.flavour is Flavour.PX4:
            emulator.parameters.set("MAV_SIGN_CFG", 2)
        emulator.handle(mavlink.MAVLink_setup_signing_message(emulator.system_id, emulator.component_id, key,
                                                              now_ticks()), now_s)
        paths.append(str(path.resolve()))
    print(f"sitl: MAVLink signing on, one key per vehicle ({run.out}/uavN.key)", flush=True)
    return paths


async def _main(run: _Run) -> int:
    from .sitl_swarm import Episode, SwarmWorld, TelemetryWatch, ZenohHub

    scenario, world, ports = run.scenario, run.world, run.ports
    n = scenario.swarm.count
    uavs = [uav_name(k) for k in range(n)]
    vehicles = vehicles_of(world)
    params = scenario.dynamics
    now_s = time.monotonic()
    emulators = [VehicleEmulator(v.system_id, run.flavour, now_s=now_s, start_world_m=v.start_world_m,
                                 yaw_rad=v.yaw_rad, dynamics=params) for v in vehicles]
    endpoints = [sitl_endpoint(v.instance, target_host=ports.host, target_port_base=ports.target_base,
                               bind_port_base=ports.bind_base) for v in vehicles]
    _write_endpoints(run, vehicles, endpoints)
    key_files = _provision_signing(run, emulators, now_s) if run.mavlink_signing else None
    faults = None
    if run.faults is not None:
        from .faults.session import FaultSession, setpoint_bound_s

        faults = FaultSession(run.faults, uavs, (run.base_config or OnboardConfig()).service.scan_timeout_s,
                              setpoint_bound_s(emulators[0]), ports.zenoh_endpoint)
        endpoints = faults.route(endpoints)
    config_paths = write_service_configs(scenario, world, ports, run.out, base=run.base_config, flavour=run.flavour,
                                         signing_key_files=key_files)
    takeoff_m = scenario.planner_settings(run.base_config.planner if run.base_config else None).altitude_m
    tolerance_m = (run.base_config or OnboardConfig()).autopilot.takeoff_tolerance_m
    episode = Episode(n, world.goal_m, scenario.arrival_radius_m, scenario.run.timeout_s, takeoff_m,
                      run.startup_timeout_s if run.spawn else math.inf,   # by hand: no start-up bound
                      airborne_tolerance_m=tolerance_m)

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    ended = asyncio.Event()

    def interrupt(name: str) -> None:
        run.interrupted = run.interrupted or name
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, interrupt, signal.Signals(sig).name)

    watch = TelemetryWatch(uavs)   # its clock is set to the world's when the world starts
    view = None
    if run.record_dir is not None or run.foxglove:
        from .sitl_view import SitlView

        view = SitlView(scenario, world, run.record_dir, run.foxglove)
        if run.foxglove:
            print(f"sitl: Foxglove live view on ws://{run.foxglove} (port {view.live.port})", flush=True)

    def from_zenoh(telemetry) -> None:   # on a Zenoh thread
        with contextlib.suppress(RuntimeError):   # the loop closed while Zenoh was still delivering
            loop.call_soon_threadsafe(watch.on_telemetry, telemetry)
        if view is not None and not isinstance(telemetry, Reject):
            view.telemetry(telemetry)

    informed = [uavs[k] for k in np.flatnonzero(world.informed)]
    print(f"sitl {scenario.name}: {n} drones (informed: {', '.join(informed) or 'none'}), {len(world.forest)} trees, "
          f"goal {list(map(float, world.goal_m))} m, arrival radius {scenario.arrival_radius_m:.1f} m, timeout "
          f"{scenario.run.timeout_s:.0f} s after take-off; {run.flavour.value} vehicles on udp "
          f"{ports.bind_base}..{ports.bind_base + n - 1} -> {ports.target_base}..{ports.target_base + n - 1}, "
          f"zenoh {ports.zenoh_endpoint}", flush=True)

    services: list[ServiceProcess] = []
    sim = None
    try:
        async with contextlib.AsyncExitStack() as stack:
            hub = stack.enter_context(ZenohHub(ports.zenoh_endpoint, uavs, on_telemetry=from_zenoh))
            server = await stack.enter_async_context(EmulatorServer(emulators, endpoints, rate_hz=run.rate_hz))
            if faults is not None:
                await stack.enter_async_context(faults)
            sensor_period_s = 1.0 / max(scenario.sensors.detections.rate_hz, scenario.sensors.lidar.rate_hz)
            sim = SwarmWorld(scenario, world, emulators, params, episode, start_s=time.monotonic(),
                             detect_rng=run.sensor_rngs[0], lidar_rng=run.sensor_rngs[1],
                             odometry_rng=run.sensor_rngs[2], max_step_s=sensor_period_s)
            watch.t0_s = time.time()
            ticker = asyncio.create_task(_tick(sim, server, hub, run.rate_hz, ended, faults, view),
                                         name="sitl-world")
            driver = None
            try:
                if run.spawn:
                    for uav, path in zip(uavs, config_paths):
                        record = None if run.record_dir is None else run.record_dir / f"{uav}.mcap"
                        services.append(await spawn_service(uav, path, run.out / f"{uav}.log", record))
                    (run.out / "pids.json").write_text(json.dumps(
                        {"sitl": os.getpid(), "services": {s.uav: s.pid for s in services}}, indent=2) + "\n")
                    print(f"started {n} pacnav-onboard services (configs and logs: {run.out}/uavN.toml, "
                          f"uavN.log)", flush=True)
                    if faults is not None:
                        async def respawn(i: int, count: int) -> ServiceProcess:
                            log_path = run.out / f"{uavs[i]}.restart{count}.log"
                            print(f"faults: restarting {uavs[i]} (log {log_path})", flush=True)
                            return await spawn_service(uavs[i], config_paths[i], log_path)

                        driver = faults.drive(sim, services, server.endpoints, hub, respawn)
                else:
                    print(f"serving until interrupted; start services with: pacnav-onboard --config "
                          f"{run.out}/uavN.toml", flush=True)
                await _supervise(run, sim, ticker, stop, ended, services)
                if driver is not None:
                    driver.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await driver
                if services:
                    await stop_services(services, run.stop_timeout_s)
            finally:
                if driver is not None:
                    driver.cancel()
                kill_all_now(services)
                ticker.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await ticker
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        kill_all_now(services)
        if view is not None:
            start_s = None if sim is None or sim.episode.start_s is None else watch.t0_s + sim.episode.start_s
            view.close(start_s)
    return _report(run, sim, watch, services, faults)


async def _tick(sim, server: EmulatorServer, hub, rate_hz: float, ended: asyncio.Event, faults=None,
                view=None) -> None:
    """The real-time world loop: absolute deadlines at `rate_hz`; after a stall it resynchronises
    instead of bursting (the world integrates the elapsed time in sub-steps). With `faults`, the
    sensor outputs pass through the fault plan's sensor faults and every tick feeds its monitor."""
    period_s = 1.0 / rate_hz
    last_s = deadline_s = time.monotonic()
    next_report_s = 0.0
    while True:
        deadline_s += period_s
        delay_s = deadline_s - time.monotonic()
        await asyncio.sleep(max(delay_s, 0.0))
        now_s = time.monotonic()
        if now_s - deadline_s > 0.25:
            deadline_s = now_s
        stamp_s = time.time()
        out = sim.step(now_s, now_s - last_s, stamp_s)
        last_s = now_s
        if view is not None:
            view.tick(stamp_s, sim.emulators)
        for endpoint in server.endpoints:
            endpoint.send(endpoint.emulator.telemetry(now_s))
        if faults is not None:
            frames, scans = faults.publish(hub, out, now_s - sim.start_s)
            faults.observe(sim, now_s)
        elif out.frames is not None or out.scans is not None:
            frames, scans = hub.publish(out)
        else:
            frames = scans = 0
        sim.frames_published += frames
        sim.scans_published += scans
        episode = sim.episode
        elapsed = episode.elapsed_s(sim.world_s)
        if elapsed is not None and not episode.ended and elapsed >= next_report_s:
            if next_report_s == 0.0:
                first, last = min(episode.airborne_at_s), max(episode.airborne_at_s)
                print(f"all {sim.count} drones airborne {last:.1f} s after the world started (first {first:.1f} s): "
                      "episode clock started", flush=True)
            else:
                _progress(sim, elapsed, now_s - sim.start_s)
            next_report_s += PROGRESS_EVERY_S
        if episode.ended and not ended.is_set():
            ended.set()


def _progress(sim, elapsed_s: float, wall_s: float) -> None:
    positions = np.array([e.state.position_world_m[:2] for e in sim.emulators])
    distance = np.linalg.norm(positions - sim.world.goal_m, axis=1)
    inside = int(np.sum(distance <= sim.episode.arrival_radius_m))
    behind = (f"; running behind real time: the world's clock slowed by {sim.truncated_s:.1f} s of "
              f"{wall_s:.0f} s" if sim.truncated_s > 0.5 else "")
    print(f"  t = {elapsed_s:5.1f} s: {inside}/{sim.count} within the arrival radius; distance to goal "
          f"{distance.min():.1f}..{distance.max():.1f} m{behind}", flush=True)


async def _supervise(run: _Run, sim, ticker: asyncio.Task, stop: asyncio.Event, ended: asyncio.Event,
                     services: list[ServiceProcess]) -> None:
    """Wait until the episode ends (with --spawn), an interrupt, a service exits, or the world loop fails.
    A service a fault plan killed is not a misbehaviour: its restart (in place in `services`) is watched."""
    waits = {asyncio.create_task(stop.wait(), name="interrupt"), ticker}
    if run.spawn:
        waits.add(asyncio.create_task(ended.wait(), name="episode"))
    exits: dict[asyncio.Task, ServiceProcess] = {}
    watched: set[int] = set()   # ids of the ServiceProcess objects with an exit task
    try:
        while True:
            for s in services:
                if id(s) not in watched:
                    watched.add(id(s))
                    exits[asyncio.create_task(s.process.wait(), name=f"exit:{s.uav}")] = s
            done, _ = await asyncio.wait(waits | set(exits), return_when=asyncio.FIRST_COMPLETED,
                                         timeout=0.5)
            for task in [t for t in done if t in exits and exits[t].killed_by_fault]:
                done.discard(task)
                del exits[task]
            if done:
                break
    finally:
        for task in waits | set(exits):
            if task is not ticker:
                task.cancel()
    t_s = sim.world_s
    if ticker in done:
        ticker.result()   # the world loop crashed: raise its error
        raise RuntimeError("the world loop stopped")
    for task in done & set(exits):
        s = exits[task]
        s.exited_early, s.exit_code = True, s.process.returncode
        run.problems.append(f"{s.uav} exited with code {s.exit_code} before the end of the episode "
                            f"(see {s.log})")
        print(f"{s.uav} exited early with code {s.exit_code}: stopping (see {s.log})", flush=True)
    if run.interrupted:
        print(f"interrupted ({run.interrupted}): stopping", flush=True)
    sim.stop_recording(t_s)


def _report(run: _Run, sim, watch, services: list[ServiceProcess], faults=None) -> int:
    from pacnav_onboard import code_revision
    from pacnav_onboard.config.schema import to_mapping

    from .metrics import RunSummary, analyse_run, describe_runs, summarize
    from .plots import plot_run
    from .runner import RunResult
    from .sitl_swarm import EpisodeEnd

    scenario, world, out = run.scenario, run.world, run.out
    episode = sim.episode
    times, positions = sim.trajectory()
    outcome = analyse_run(times, positions, world.forest, world.goal_m, scenario.arrival_radius_m,
                          scenario.swarm.body_radius_m, scenario.run.timeout_s)
    if episode.start_s is None:
        outcome = dataclasses.replace(outcome, success=False, time_to_goal_s=None)
    for s in services:
        if s.exited_early or s.killed_by_fault:
            continue
        if s.killed:
            run.problems.append(f"{s.uav} did not exit within {run.stop_timeout_s:g} s of SIGTERM: killed")
        elif s.exit_code != 0:
            run.problems.append(f"{s.uav} exited with code {s.exit_code} after SIGTERM (see {s.log})")
    if run.spawn and episode.end == EpisodeEnd.NO_TAKEOFF:
        missing = [uav_name(i) for i, t in enumerate(episode.airborne_at_s) if t is None]
        run.problems.append(f"not airborne within {run.startup_timeout_s:g} s: {', '.join(missing)}")

    wall_s = time.perf_counter() - run.started_wall_s
    sim_time_s = max(float(times[-1]), 0.0) if episode.start_s is not None else 0.0
    switches = np.array([watch.switches[u] for u in watch.uavs], dtype=np.int64)
    summary = RunSummary(scenario.seed, outcome, scenario.swarm.count, int(switches.sum()), sim_time_s, wall_s,
                         informed=tuple(np.flatnonzero(world.informed).tolist()))
    metrics = describe_runs(summarize([summary], scenario.name, "pacnav", scenario.seed, wall_s),
                            scenario_file=str(run.scenario_path), scenario=to_mapping(scenario),
                            config=to_mapping(run.base_config or OnboardConfig()), code=code_revision())
    if faults is not None:
        metrics["faults"] = faults.report()
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    result = RunResult(scenario.name, "pacnav (sitl)", scenario.seed, world, scenario.arrival_radius_m,
                       scenario.swarm.body_radius_m, times, positions[..., :2], switches, outcome, wall_s,
                       heights_m=positions[..., 2])
    png = plot_run(result, out / "run.png")

    ok = not run.problems
    code = 0 if ok else 1
    if ok and run.spawn and run.interrupted and episode.end == EpisodeEnd.STOPPED:   # cut short: unfinished
        code = 128 + signal.Signals[run.interrupted].value
    report = {
        "ok": ok, "problems": run.problems, "interrupted": run.interrupted,
        "scenario": scenario.name, "seed": scenario.seed, "flavour": run.flavour.value, "spawn": run.spawn,
        "ports": {"vehicles_bind": [run.ports.bind_base, run.ports.bind_base + scenario.swarm.count - 1],
                  "services_udpin": [run.ports.target_base, run.ports.target_base + scenario.swarm.count - 1],
                  "zenoh": run.ports.zenoh_endpoint},
        "episode": {"end": episode.end, "clock": "starts when every drone is airborne at its take-off height",
                    "started_at_world_s": episode.start_s, "ended_at_world_s": episode.end_s,
                    "airborne_at_world_s": episode.airborne_at_s, "informed": [uav_name(i) for i in
                                                                               np.flatnonzero(world.informed)]},
        "services": [s.as_json() for s in services],
        "world_loop": {"rate_hz": run.rate_hz, "ticks": sim.ticks, "late_ticks": sim.late_ticks,
                       "truncated_s": sim.truncated_s, "behind_real_time": sim.truncated_s > 0.5,
                       "max_step_s": sim.max_step_s, "world_s": sim.world_s, "frames_published": sim.frames_published,
                       "scans_published": sim.scans_published},
        "telemetry": {"received": watch.received, "phases_at_world_s": watch.phases,
                      "target_switches": watch.switches, "rejected": watch.rejected,
                      "last_counters": watch.counters()},
        "wall_time_s": wall_s,
    }
    (out / "sitl.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")

    _print_outcome(run, outcome, episode, sim_time_s, services)
    if sim.truncated_s > 0.5:
        print(f"  world loop: ran behind real time by {sim.truncated_s:.1f} s of {wall_s:.0f} s (the machine could "
              f"not keep up; the world's clock slowed rather than step more than {sim.max_step_s:g} s per tick)",
              flush=True)
    print(f"wrote {out / 'metrics.json'}, {png} and {out / 'sitl.json'}", flush=True)
    for problem in run.problems:
        print(f"problem: {problem}", file=sys.stderr, flush=True)
    return code


def _print_outcome(run: _Run, outcome, episode, sim_time_s: float, services: list[ServiceProcess]) -> None:
    from .sitl_swarm import EpisodeEnd

    scenario = run.scenario
    if outcome.success:
        head = (f"success: the whole swarm within {scenario.arrival_radius_m:.1f} m of the goal "
                f"{outcome.time_to_goal_s:.1f} s after take-off")
    elif outcome.collisions:
        head = "failed: collision"
    elif episode.end == EpisodeEnd.TIMEOUT:
        head = f"failed: not every drone arrived within {scenario.run.timeout_s:.0f} s"
    elif episode.end == EpisodeEnd.NO_TAKEOFF:
        head = f"failed: the swarm was not airborne within {run.startup_timeout_s:.0f} s"
    else:
        head = f"stopped after {sim_time_s:.1f} s of episode"
    print(f"{scenario.name} (full stack): {head}", flush=True)
    print(f"  collisions: {outcome.uav_uav} UAV-UAV, {outcome.uav_tree} UAV-tree; min separation "
          f"{outcome.min_separation_m:.2f} m, min trunk clearance {outcome.min_tree_clearance_m:.2f} m", flush=True)
    if services:
        print("  services: " + ", ".join(
            f"{s.uav} {'killed' if s.killed else f'exit {s.exit_code}'}"
            + (" (early)" if s.exited_early else "") for s in services), flush=True)
