"""`pacnav-onboard`: run the service, or validate a configuration file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pacnav_onboard.config.settings import DEFAULT_HEADER, load_config
from pacnav_onboard.config.schema import SettingsError, render_toml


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
        sys.stdout.write(render_toml(config, f"effective configuration of {args.file}\n" + DEFAULT_HEADER))
        return 0
    parser = argparse.ArgumentParser(prog="pacnav-onboard", description="PACNav onboard service.",
                                     epilog="pacnav-onboard check-config FILE validates a file.")
    parser.add_argument("--config", required=True, help="the drone's TOML configuration")
    parser.add_argument("--record", type=Path, metavar="FILE.mcap",
                        help="record the flight to this file (docs/recording.md); [record] enabled records too")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except SettingsError as exc:
        print(exc, file=sys.stderr)
        return 2
    from pacnav_onboard.service.service import run   # the asyncio shell and its drivers load only when the service runs

    return run(config, args.record)


if __name__ == "__main__":
    sys.exit(main())
