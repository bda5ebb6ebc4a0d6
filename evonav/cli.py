"""Command-line entry point: ``evonav <command>``. Filled in below; see ``evonav --help``."""

from __future__ import annotations

import argparse
import sys

from evonav import __version__


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evonav", description=__doc__)
    parser.add_argument("--version", action="version", version=f"evonav {__version__}")
    sub = parser.add_subparsers(dest="command")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
