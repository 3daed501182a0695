"""What both command lines (`pacnav-onboard`, `pacnav-sim`) share: a user error is one line naming the
argument, exit status 2; `--version` names the code; numbers are checked where they are parsed."""

from __future__ import annotations

import argparse


class Parser(argparse.ArgumentParser):
    """argparse that reports a user error in one line with where to find help, exit status 2, and
    keeps the examples of its epilog as written."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def version_text(program: str) -> str:
    from pacnav_onboard import code_revision   # may ask git: only when asked for

    revision = code_revision()
    commit = revision["git_commit"]
    where = f", git {commit[:12]}{' with local changes' if revision['git_dirty'] else ''}" if commit else ""
    return f"{program} {revision['version'] or 'unknown'} (sources {revision['sources_digest']}{where})"


class Version(argparse.Action):
    """`--version`: the version and the code revision, worked out only when asked for."""

    def __init__(self, option_strings, dest, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print the version and the code revision, then exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text(parser.prog.split()[0]))
        parser.exit(0)


def integer_at_least(least: int):
    """An argparse `type`: an integer >= `least`."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be >= {least}, got {value}")
        return value

    parse.__name__ = f"integer >= {least}"
    return parse


seed = integer_at_least(0)          # numpy's SeedSequence takes non-negative integers
count = integer_at_least(1)
workers = integer_at_least(0)       # 0 = every core
