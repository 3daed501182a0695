"""What the full-stack SITL lays out before it runs: the world of a seed (drawn as `pacnav-sim run`
draws it), one vehicle per drone on the ground at its start point, the ports every vehicle and service
uses, and the config file each service is started with."""

from __future__ import annotations

import dataclasses
import random
import socket
from dataclasses import dataclass
from pathlib import Path


from drivers.autopilot import Flavour
from pacnav_onboard.config.schema import SettingsError
from pacnav_onboard.config.settings import OnboardConfig

from .world import uav_name

ZENOH_PORT = 7447


@dataclass(frozen=True)
class SitlVehicle:
    instance: int
    system_id: int
    start_world_m: tuple[float, float, float]
    yaw_rad: float


def load_world(scenario_path: str | Path, seed: int | None = None):
    """(scenario, world, [detection, lidar, odometry] generators) for `seed` (default: the scenario's;
    the returned scenario carries the seed used)."""
    from .runner import run_rngs
    from .scenario import load_scenario
    from .world import make_world

    scenario = load_scenario(scenario_path)
    if seed is not None:
        scenario = dataclasses.replace(scenario, seed=seed)
    world_rng, *sensor_rngs = run_rngs(scenario.seed)
    return scenario, make_world(scenario, world_rng), sensor_rngs


def vehicles_of(world) -> list[SitlVehicle]:
    return [SitlVehicle(k, k + 1, (float(x), float(y), 0.0), world.start_yaw_rad)
            for k, (x, y) in enumerate(world.start_positions_m)]


def load_vehicles(scenario_path: str | Path) -> list[SitlVehicle]:
    """The drones of a scenario, on the ground at their start points, facing as the scenario says.
    The one place that reads the world, so the SITL lays vehicles out as the in-process simulator does."""
    return vehicles_of(load_world(scenario_path)[1])


# ---------------------------------------------------------------------------------------------------
# ports


@dataclass(frozen=True)
class SitlPorts:
    """Vehicle k binds `bind_base + k` and sends to `target_base + k`, where its service listens; the
    simulator's Zenoh session listens on `zenoh_port`."""

    count: int
    target_base: int = 14540
    bind_base: int = 14580
    zenoh_port: int = ZENOH_PORT
    host: str = "127.0.0.1"

    def service_connection(self, k: int) -> str:
        return f"udpin:{self.host}:{self.target_base + k}"

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/{self.host}:{self.zenoh_port}"

    def overlaps(self) -> bool:
        ranges = [range(self.target_base, self.target_base + self.count),
                  range(self.bind_base, self.bind_base + self.count)]
        return bool(set(ranges[0]) & set(ranges[1]))


def _free(port: int, kind: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, kind) as sock:
        if kind == socket.SOCK_STREAM:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # TIME_WAIT is no obstacle
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def _udp_block_free(base: int, count: int, host: str) -> bool:
    return 0 < base and base + count <= 65536 and all(_free(base + k, socket.SOCK_DGRAM, host) for k in range(count))


def choose_ports(wanted: SitlPorts, *, spawn: bool, rng: random.Random | None = None) -> SitlPorts:
    """The ports to use. With `spawn` (this process starts the services, so nobody else needs the
    convention) the MAVLink ports move to a free block below the ephemeral range when any of `wanted`
    is taken; without it the vehicles bind `wanted` (an error if taken) and the service ports belong to
    whoever runs the services. The Zenoh port moves when taken in both cases (the generated configs and
    sitl_endpoints.json say where it is)."""
    rng = rng or random.Random()
    ports = wanted
    n, host = wanted.count, wanted.host
    if not spawn and not _udp_block_free(ports.bind_base, n, host):
        raise SettingsError([f"UDP ports {ports.bind_base}..{ports.bind_base + n - 1} of the vehicles are in use "
                             "(another SITL running?): stop it, or add --spawn to fly on free ports"],
                            "pacnav-sim sitl")
    if spawn and not (_udp_block_free(ports.target_base, n, host) and _udp_block_free(ports.bind_base, n, host)):
        for _ in range(200):
            base = rng.randrange(20000, 30000 - 2 * n)
            if _udp_block_free(base, 2 * n, host):
                ports = dataclasses.replace(ports, target_base=base, bind_base=base + n)
                break
        else:
            raise OSError("no free block of UDP ports for the vehicles")
    if not _free(ports.zenoh_port, socket.SOCK_STREAM, host):
        for _ in range(200):
            port = rng.randrange(30000, 32000)
            if _free(port, socket.SOCK_STREAM, host):
                ports = dataclasses.replace(ports, zenoh_port=port)
                break
        else:
            raise OSError("no free TCP port for the Zenoh session")
    return ports


# ---------------------------------------------------------------------------------------------------
# service configs


def service_config(scenario, world, instance: int, ports: SitlPorts, *, base: OnboardConfig | None = None,
                   flavour: Flavour = Flavour.PX4, signing_key_file: str = "") -> OnboardConfig:
    """Drone `instance`'s onboard config: `base` (default: the built-in defaults) with the scenario's
    [planner] overrides and, only if informed, the goal in its own local frame (`runner.drone_config`,
    as `pacnav-sim run` flies it), connected to its emulated autopilot and to the simulator's Zenoh
    session, taking off by itself to the planner's altitude."""
    from .runner import drone_config

    config = drone_config(base or OnboardConfig(), scenario, world, instance)
    return dataclasses.replace(
        config,
        autopilot=dataclasses.replace(config.autopilot, connection=ports.service_connection(instance),
                                      flavour=flavour.value, system_id=instance + 1,
                                      takeoff_altitude_m=config.planner.altitude_m,
                                      signing_key_file=signing_key_file or config.autopilot.signing_key_file),
        zenoh=dataclasses.replace(config.zenoh, mode="peer", listen=(), connect=(ports.zenoh_endpoint,)),
        service=dataclasses.replace(config.service, uav=uav_name(instance), auto_takeoff=True))


def write_service_configs(scenario, world, ports: SitlPorts, out: Path, *, base: OnboardConfig | None = None,
                          flavour: Flavour = Flavour.PX4, signing_key_files: list[str] | None = None) -> list[Path]:
    """DIR/uav<k+1>.toml for every drone; `pacnav-onboard check-config` accepts each. With
    `signing_key_files`, drone k signs with the k-th key."""
    from pacnav_onboard.config.settings import DEFAULT_HEADER
    from pacnav_onboard.config.schema import render_toml

    paths = []
    for k in range(scenario.swarm.count):
        config = service_config(scenario, world, k, ports, base=base, flavour=flavour,
                                signing_key_file=signing_key_files[k] if signing_key_files else "")
        role = (f"informed: goal {list(config.mission.goal_enu_m)} m in its own local frame"
                if config.mission.goal_enu_m is not None else "uninformed")
        header = (f"Generated by pacnav-sim sitl for {uav_name(k)} (MAVLink system {k + 1}) of scenario "
                  f"{scenario.name!r}, seed {scenario.seed}; {role}.\n" + DEFAULT_HEADER)
        path = out / f"{uav_name(k)}.toml"
        path.write_text(render_toml(config, header))
        paths.append(path)
    return paths
