"""`pacnav-onboard`: run the service, or validate a configuration file.

Every user error (a bad file, a bad argument) is one line on stderr and exit status 2, which the
systemd unit does not restart (`RestartPreventExitStatus=2`); the whole file is validated before the
service warms up.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pacnav_onboard.command_line import Parser, Version
from pacnav_onboard.config.settings import DEFAULT_HEADER, OnboardConfig, load_config
from pacnav_onboard.config.schema import SettingsError, render_toml

EXAMPLES = """commands:
  pacnav-onboard --config FILE        run the service with this drone's configuration
  pacnav-onboard check-config FILE    validate FILE; print the effective configuration (exit 0)
                                      or every error with its key (exit 2)

examples:
  pacnav-onboard check-config /etc/pacnav/uav1.toml
  pacnav-onboard --config /etc/pacnav/uav1.toml

exit status: 0 stopped by SIGTERM/SIGINT, 1 a crash (systemd restarts it), 2 a bad configuration
or argument (not restarted). Every key: config/default.toml."""


def _loaded(path: str) -> OnboardConfig | None:
    """The whole config at `path` validated, or None after printing its errors (one line for one)."""
    try:
        config = load_config(path)
    except SettingsError as exc:
        print(exc, file=sys.stderr)
        return None
    if (problem := signing_error(config)) is not None:
        print(f"{path}: {problem}", file=sys.stderr)
        return None
    return config


def _check_config(argv: list[str]) -> int:
    parser = Parser(prog="pacnav-onboard check-config",
                    description="Validate a drone's configuration file as the service would before starting, "
                                "and print the effective configuration (every key, defaults filled in).",
                    epilog="example: pacnav-onboard check-config /etc/pacnav/uav1.toml")
    parser.add_argument("file", help="the TOML file to check")
    args = parser.parse_args(argv)
    config = _loaded(args.file)
    if config is None:
        return 2
    sys.stdout.write(render_toml(config, f"effective configuration of {args.file}\n" + DEFAULT_HEADER))
    return 0


def signing_error(config: OnboardConfig) -> str | None:
    """One line on why the MAVLink signing keys cannot be used (file, mode, size, backend), or None."""
    from drivers.mavlink_signing import SigningError, load_key

    autopilot = config.autopilot
    if not autopilot.signing_key_file:
        return None
    if autopilot.backend != "pymavlink":
        return f"autopilot.signing_key_file: the {autopilot.backend} backend cannot sign; use backend = \"pymavlink\""
    try:
        load_key(autopilot.signing_key_file)
    except SigningError as error:
        return f"autopilot.{error}"
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["check-config"]:
        return _check_config(argv[1:])
    parser = Parser(prog="pacnav-onboard", usage="pacnav-onboard --config FILE | check-config FILE | --version",
                    description="PACNav onboard service: one process per drone, MAVLink to its autopilot, "
                                "sensors and telemetry on Zenoh.", epilog=EXAMPLES)
    parser.add_argument("--config", required=True, metavar="FILE", help="the drone's TOML configuration")
    parser.add_argument("--version", action=Version)
    parser.add_argument("--record", type=Path, metavar="FILE.mcap",
                        help="record the flight to this file (docs/recording.md); [record] enabled records too")
    args = parser.parse_args(argv)
    config = _loaded(args.config)
    if config is None:
        return 2
    from drivers.zenoh_tls import TlsConfigError, check_tls
    # the asyncio shell and its drivers load only when the service runs
    from pacnav_onboard.service.service import end_process, run

    try:
        check_tls(config.zenoh)   # a bad certificate is a configuration error: one line, exit 2, no restart
    except TlsConfigError as exc:
        print(f"pacnav-onboard: {exc}", file=sys.stderr)
        return 2
    end_process(run(config, args.record))


if __name__ == "__main__":
    sys.exit(main())
