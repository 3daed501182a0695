"""Every user error is one line naming the key or argument, exit status 2, no traceback, and comes before
any work: the service's config is checked whole before warming up, the simulator's output paths before
the first run. Earlier results are never overwritten without --force."""

import json
import socket
from pathlib import Path

import pytest

from pacnav_onboard.config.schema import SettingsError, from_mapping
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.service import cli as service_cli
from sim_bridge import cli as sim_cli
from sim_bridge.sitl_config import SitlPorts, choose_ports

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "config" / "scenarios" / "small.toml"


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


def config_errors(mapping: dict) -> list[str]:
    with pytest.raises(SettingsError) as info:
        from_mapping(OnboardConfig, mapping)
    return info.value.errors


# -- the onboard config: what the drivers would reject later ---------------------------------------


@pytest.mark.parametrize("connection, says", [
    ("bogus:foo", "unknown kind 'bogus'"),
    ("udpin:0.0.0.0:99999", "PORT in 1..65535"),
    ("udpin:0.0.0.0:0", "PORT in 1..65535"),
    ("udpin:0.0.0.0", "PORT in 1..65535"),
    ("udpout::14540", "needs the HOST"),
    ("udpout:my_host!:14540", "neither an IPv4 address nor a host name"),
    ("udpin:300.1.1.1:14540", "neither an IPv4 address nor a host name"),
    ("serial:ttyAMA0:921600", "must be a path"),
    ("serial:/dev/ttyAMA0", "BAUD a positive integer"),
    ("serial:/dev/ttyAMA0:12345", "baud rate 12345 is not one of"),
    ("14540", "expected KIND:"),
])
def test_a_connection_the_link_cannot_open_is_named_with_its_key(connection, says):
    (error,) = config_errors({"autopilot": {"connection": connection}})
    assert error.startswith("autopilot.connection: ") and says in error and repr(connection) in error


@pytest.mark.parametrize("connection", ["udpin:0.0.0.0:14540", "udp:127.0.0.1:14550", "udpout:192.168.144.10:14540",
                                        "udpout:fc.local:14540", "serial:/dev/ttyAMA0:921600", "serial:COM3:57600"])
def test_connections_the_link_opens_are_accepted(connection):
    assert from_mapping(OnboardConfig, {"autopilot": {"connection": connection}}).autopilot.connection == connection


def test_zenoh_endpoints_names_and_prefixes_are_checked_element_by_element():
    errors = config_errors({"zenoh": {"connect": ["tcp/127.0.0.1:7447", "foo", "tcp/1.2.3.4:0", "carrier/x:1"],
                                      "listen": ["tcp/0.0.0.0:0", "tcp/127.0.0.1"], "key_prefix": "a//b"},
                            "service": {"uav": "uav 1"}})
    assert sorted(e.split(":")[0] for e in errors) == [
        "service.uav", "zenoh.connect[1]", "zenoh.connect[2]", "zenoh.connect[3]", "zenoh.key_prefix",
        "zenoh.listen[1]"]
    assert any("expected PROTOCOL/ADDRESS" in e and "'foo'" in e for e in errors)
    assert any("unknown protocol 'carrier'" in e for e in errors)
    assert from_mapping(OnboardConfig, {"zenoh": {"connect": ["tcp/[::1]:7447", "udp/localhost:7448#iface=lo"],
                                                  "key_prefix": "fleet/a"}}).zenoh.key_prefix == "fleet/a"


def run_service(argv, capsys, monkeypatch) -> tuple[int, str]:
    """`pacnav-onboard` in this process; starting the service itself is a test failure."""
    from pacnav_onboard.service import service

    monkeypatch.setattr(service, "run", lambda config: pytest.fail("the service started"))
    code = service_cli.main(argv)
    return code, capsys.readouterr().err


def test_the_service_refuses_a_bad_connection_before_warming_up(tmp_path, capsys, monkeypatch):
    path = tmp_path / "uav1.toml"
    path.write_text('[autopilot]\nconnection = "udpin:0.0.0.0:99999"\n')
    code, err = run_service(["--config", str(path)], capsys, monkeypatch)
    assert code == 2
    assert one_line(err).startswith(f"{path}: autopilot.connection: expected udpin:HOST:PORT with PORT in 1..65535")
    assert service_cli.main(["check-config", str(path)]) == 2          # check-config catches the same
    assert "autopilot.connection" in one_line(capsys.readouterr().err)


@pytest.mark.parametrize("make, says", [
    (lambda d: d, "is a directory, not a TOML file"),
    (lambda d: d / "missing.toml", "file not found"),
    (lambda d: (d / "latin1.toml").write_bytes(b'[service]\nuav = "\xe9"\n') and d / "latin1.toml",
     "not UTF-8 text"),
])
def test_a_config_path_that_is_not_a_readable_toml_file_is_one_line(tmp_path, capsys, monkeypatch, make, says):
    path = make(tmp_path)
    code, err = run_service(["--config", str(path)], capsys, monkeypatch)
    assert code == 2 and one_line(err).startswith(f"{path}: {says}")


def test_service_help_lists_check_config_and_version_names_the_code(capsys):
    with pytest.raises(SystemExit) as exit_:
        service_cli.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "check-config FILE" in out and "examples:" in out and "--version" in out
    with pytest.raises(SystemExit) as exit_:
        service_cli.main(["--version"])
    from pacnav_onboard import code_revision

    assert exit_.value.code == 0
    assert one_line(capsys.readouterr().out).startswith(
        f"pacnav-onboard 0.1.0 (sources {code_revision()['sources_digest']}")


# -- pacnav-sim: arguments and outputs, before any work -------------------------------------------


@pytest.fixture
def no_work(monkeypatch):
    """Flying anything is a test failure: the errors must come first."""
    def fly(*args, **kwargs):
        pytest.fail("work started before the arguments were checked")

    monkeypatch.setattr(sim_cli, "run_episode", fly)
    monkeypatch.setattr(sim_cli.executor, "execute", fly)
    monkeypatch.setattr("sim_bridge.kernels.prepare", fly)


def sim_error(argv, capsys) -> str:
    assert sim_cli.main(argv) == 2
    return one_line(capsys.readouterr().err)


@pytest.mark.parametrize("argv, says", [
    (["run", "--scenario", str(SMALL), "--seed", "-1"], "argument --seed: must be >= 0, got -1"),
    (["batch", "--scenario", str(SMALL), "--runs", "3", "--json", "x.json", "--workers", "-3"],
     "argument --workers: must be >= 0, got -3"),
    (["batch", "--scenario", str(SMALL), "--runs", "0", "--json", "x.json"], "argument --runs: must be >= 1, got 0"),
    (["run", "--scenario", str(SMALL), "--seed", "seven"], "argument --seed: expected an integer, got 'seven'"),
    (["sitl", "--scenario", str(SMALL), "--seed", "-2"], "argument --seed: must be >= 0, got -2"),
])
def test_bad_numbers_are_one_line_naming_the_argument(argv, says, capsys, no_work):
    with pytest.raises(SystemExit) as exit_:
        sim_cli.main(argv)
    assert exit_.value.code == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"pacnav-sim {argv[0]}: {says}") and line.endswith("--help)")


def test_a_scenario_that_is_not_utf8_or_a_directory_is_one_line(tmp_path, capsys, no_work):
    bad = tmp_path / "s.toml"
    bad.write_bytes(b"name = '\xff'\n")
    assert "not UTF-8 text" in sim_error(["run", "--scenario", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert "is a directory" in sim_error(["run", "--scenario", str(tmp_path), "--out", str(tmp_path / "o")], capsys)
    assert "is a directory" in sim_error(["run", "--scenario", str(SMALL), "--config", str(tmp_path),
                                          "--out", str(tmp_path / "o")], capsys)


def test_run_outputs_are_checked_before_the_run(tmp_path, capsys, no_work):
    a_file = tmp_path / "taken"
    a_file.write_text("")
    assert sim_error(["run", "--scenario", str(SMALL), "--out", str(a_file)], capsys) == (
        f"pacnav-sim run: --out {a_file}: is a file, not a directory")
    inside = sim_error(["run", "--scenario", str(SMALL), "--out", str(a_file / "sub")], capsys)
    assert inside == f"pacnav-sim run: --out {a_file / 'sub'}: {a_file} is a file, so the directory cannot be created"
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "metrics.json").write_text("{}")
    assert "holds an earlier run (metrics.json)" in sim_error(["run", "--scenario", str(SMALL), "--out", str(earlier)],
                                                              capsys)
    assert "add --force" in sim_error(["sitl", "--scenario", str(SMALL), "--out", str(earlier)], capsys)


def test_batch_json_is_checked_before_the_runs(tmp_path, capsys, no_work):
    batch = ["batch", "--scenario", str(SMALL), "--runs", "2", "--json"]
    assert sim_error([*batch, str(tmp_path)], capsys).startswith(f"pacnav-sim batch: --json {tmp_path}: is a directory")
    earlier = tmp_path / "m.json"
    earlier.write_text("{}")
    assert "exists (an earlier result)" in sim_error([*batch, str(earlier)], capsys)
    assert earlier.read_text() == "{}"


def test_tune_out_naming_a_directory_is_refused_before_the_study(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sim_bridge.tune.run_tune", lambda args: pytest.fail("the study started"))
    line = sim_error(["tune", "--scenario", str(SMALL), "--trials", "1", "--storage", "sqlite:///x.db",
                      "--out", str(tmp_path)], capsys)
    assert line.startswith(f"pacnav-sim tune: --out {tmp_path}: is a directory")


@pytest.fixture
def tiny(tmp_path):
    text = SMALL.read_text().replace("timeout_s = 60.0", "timeout_s = 2.0")
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def test_run_without_out_never_overwrites_and_force_replaces(tiny, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["run", "--scenario", str(tiny), "--seed", "3"]
    assert sim_cli.main(argv) == 0 and sim_cli.main(argv) == 0
    first, second = Path("out/small-pacnav-seed3"), Path("out/small-pacnav-seed3-2")   # the scenario's name
    assert (first / "metrics.json").exists() and (second / "metrics.json").exists()
    (first / "metrics.json").write_text("{}")
    assert sim_cli.main([*argv, "--out", str(first), "--force"]) == 0
    assert json.loads((first / "metrics.json").read_text())["seed"] == 3
    capsys.readouterr()


def test_metrics_json_records_the_inputs_and_the_code(tiny, tmp_path, capsys):
    from pacnav_onboard import code_revision

    assert sim_cli.main(["batch", "--scenario", str(tiny), "--runs", "1", "--seed", "4", "--quiet",
                         "--json", str(tmp_path / "m.json")]) == 0
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics["schema_version"] == 2
    assert metrics["inputs"]["scenario_file"] == str(tiny) and metrics["inputs"]["scenario"]["run"]["timeout_s"] == 2.0
    assert metrics["inputs"]["onboard_config"]["planner"]["navigator"] == "pacnav"
    assert metrics["code"]["sources_digest"] == code_revision()["sources_digest"]
    run = metrics["per_run"][0]
    assert run["informed_drones"] and set(run["arrival_time_by_drone_s"]) == {f"uav{k + 1}" for k in range(run["drones"])}
    capsys.readouterr()


def test_sitl_without_spawn_on_taken_vehicle_ports_is_one_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        wanted = SitlPorts(2, port + 100 if port < 65000 else port - 200, port, 7447, "127.0.0.1")
        with pytest.raises(SettingsError) as info:
            choose_ports(wanted, spawn=False)
    assert str(info.value) == (f"pacnav-sim sitl: UDP ports {port}..{port + 1} of the vehicles are in use (another "
                               "SITL running?): stop it, or add --spawn to fly on free ports")


@pytest.mark.parametrize("command", ["run", "batch", "sitl", "tune"])
def test_every_command_has_a_description_and_examples(command, capsys):
    with pytest.raises(SystemExit):
        sim_cli.main([command, "--help"])
    out = capsys.readouterr().out
    usage, description = out.split("\n\n")[:2]
    assert usage.startswith(f"usage: pacnav-sim {command}") and len(description.split()) > 10
    assert "examples:\n  pacnav-sim " + command in out
