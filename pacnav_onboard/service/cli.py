"""`pacnav-onboard`: run the service, or validate a configuration file."""

from __future__ import annotations

import argparse
import sys

from pacnav_onboard.config.settings import DEFAULT_HEADER, OnboardConfig, load_config
from pacnav_onboard.config.schema import SettingsError, render_toml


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
        parser = argparse.ArgumentParser(prog="pacnav-onboard check-config",
                                         description="Validate a configuration file; print the effective config.")
        parser.add_argument("file")
        args = parser.parse_args(argv[1:])
        try:
            config = load_config(args.file)
        except SettingsError as exc:
            print(exc, file=sys.stderr)
            return 2
        if (problem := signing_error(config)) is not None:
            print(f"{args.file}: {problem}", file=sys.stderr)
            return 2
        sys.stdout.write(render_toml(config, f"effective configuration of {args.file}\n" + DEFAULT_HEADER))
        return 0
    parser = argparse.ArgumentParser(prog="pacnav-onboard", description="PACNav onboard service.",
                                     epilog="pacnav-onboard check-config FILE validates a file.")
    parser.add_argument("--config", required=True, help="the drone's TOML configuration")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except SettingsError as exc:
        print(exc, file=sys.stderr)
        return 2
    if (problem := signing_error(config)) is not None:
        print(f"{args.config}: {problem}", file=sys.stderr)
        return 2
    from pacnav_onboard.service.service import run   # the asyncio shell and its drivers load only when the service runs

    return run(config)


if __name__ == "__main__":
    sys.exit(main())
