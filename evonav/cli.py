"""evonav: evolutionary LLM reward design for crowd navigation (a reproduction of EvoNav).

Every pipeline stage is callable here as well as from its notebook (``dvc repro`` runs the
notebooks through papermill; both call ``evonav.stages.<name>.run(params, outdir)``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from pathlib import Path

from evonav import __version__


def available_stages() -> list[str]:
    import evonav.stages

    return sorted(m.name for m in pkgutil.iter_modules(evonav.stages.__path__) if not m.name.startswith("_"))


def _cmd_stage(args: argparse.Namespace) -> int:
    from evonav.params import load_params

    stages = available_stages()
    if args.name not in stages:
        print(f"evonav: unknown stage {args.name!r}; available: {', '.join(stages)}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"evonav.stages.{args.name}")
    params = load_params(args.params)
    outdir = args.outdir or f"out/{args.name}"
    from evonav.stages._errors import StageError

    try:
        if args.setting:
            module.run(params, outdir, setting=args.setting)
        else:
            module.run(params, outdir)
    except StageError as e:  # a stated reason, not a bug: one message, no traceback
        if args.traceback:
            raise
        print(f"evonav stage {args.name}: stopped: {e}\n(details: {outdir}/log.txt and "
              f"{outdir}/run.json; finished results are kept)", file=sys.stderr)
        return 1
    print(f"stage {args.name}: wrote {outdir}")
    return 0


def _cmd_preset(args: argparse.Namespace) -> int:
    from evonav.params import use_preset

    dst = use_preset(args.name, args.target)
    print(f"params: preset {args.name} -> {dst}")
    return 0


def _cmd_interface(args: argparse.Namespace) -> int:
    from evonav.rewards.interface import interface_markdown

    print(interface_markdown())
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    from evonav.params import load_params

    p = load_params(args.params)
    print(json.dumps(p if not args.group else p[args.group], indent=2, sort_keys=True))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="evonav", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"evonav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("stage", help="run one pipeline stage without Jupyter")
    p.add_argument("name", help="stage name: " + ", ".join(available_stages()))
    p.add_argument("--params", default="params.yaml", help="params file (default: params.yaml)")
    p.add_argument("--outdir", default=None, help="output folder (default: out/<name>)")
    p.add_argument("--setting", default=None,
                   help="random | no_random, for the per-setting stages (default: the first of "
                        "params 'settings')")
    p.add_argument("--traceback", action="store_true",
                   help="show the Python traceback of a stage that stops with a stated reason")
    p.set_defaults(func=_cmd_stage)

    p = sub.add_parser("preset", help="switch params.yaml to a preset (smoke, laptop, paper)")
    p.add_argument("name", choices=["smoke", "laptop", "paper"])
    p.add_argument("--target", default=None, help="file to write (default: params.yaml at the repo root)")
    p.set_defaults(func=_cmd_preset)

    p = sub.add_parser("params", help="print the resolved params (or one group) as JSON")
    p.add_argument("group", nargs="?", default=None)
    p.add_argument("--params", default="params.yaml")
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("interface", help="print the reward state interface (compute_reward(inst, traj))")
    p.set_defaults(func=_cmd_interface)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
