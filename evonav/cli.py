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
from evonav.params import PRESETS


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
    from evonav.llm.errors import LLMError
    from evonav.stages._errors import StageError

    try:
        if args.method:
            module.run(params, outdir, method=args.method)
        elif args.setting:
            module.run(params, outdir, setting=args.setting)
        else:
            module.run(params, outdir)
    except StageError as e:  # a stated reason, not a bug: one message, no traceback
        if args.traceback:
            raise
        print(f"evonav stage {args.name}: stopped: {e}\n(details: {outdir}/log.txt and "
              f"{outdir}/run.json; finished results are kept)", file=sys.stderr)
        return 1
    except LLMError as e:  # the server went away or rejected a request mid-run: its message says what to do
        if args.traceback:
            raise
        print(f"evonav stage {args.name}: stopped: the LLM server failed: {e}\n(details: "
              f"{outdir}/log.txt and {outdir}/run.json; finished results are kept, a re-run "
              f"resumes)", file=sys.stderr)
        return 1
    print(f"stage {args.name}: wrote {outdir}")
    return 0


def _cmd_preset(args: argparse.Namespace) -> int:
    from evonav.params import use_preset

    dst = use_preset(args.name, args.target)
    print(f"params: preset {args.name} -> {dst}")
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    """``evonav plan``: what a preset schedules per stage, with estimated hours."""
    from dataclasses import replace

    from evonav.params import load_params, load_preset
    from evonav.report.plan import build_plan
    from evonav.report.plan_model import Machine
    from evonav.report.plan_rates import Rates
    from evonav.report.plan_render import as_json, check_table, render

    source = f"presets/{args.preset}.yaml" if args.preset else str(args.params)
    try:
        params = load_preset(args.preset) if args.preset else load_params(args.params)
    except (OSError, ValueError) as e:
        print(f"evonav plan: cannot read {source}: {e}", file=sys.stderr)
        return 2
    machine = Machine.from_params(params)
    if args.cores is not None:
        machine = replace(machine, cores=args.cores)
    if args.gpus is not None:
        machine = replace(machine, gpus=args.gpus)
    rates = Rates.load()
    try:
        plans = build_plan(params, rates, machine)
    except (KeyError, ValueError, TypeError) as e:
        print(f"evonav plan: cannot plan {source}: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    if args.check:
        from evonav.report.plan_check import compare, recorded

        rows = compare(plans, recorded(args.check, params))
        if args.json:
            print(json.dumps({"check": rows}, indent=2))
        else:
            print(check_table(rows), end="")
        return 1 if any(r["check"] == ">" for r in rows) else 0
    if args.json:
        print(json.dumps(as_json(params, plans, rates, machine, source), indent=2))
    else:
        print(render(params, plans, rates, machine, source), end="")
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
    p.add_argument("--method", default=None,
                   help="evonav | eureka | card, for the per-method stage replication (default: "
                        "the first of params replication.methods)")
    p.add_argument("--traceback", action="store_true",
                   help="show the Python traceback of a stage that stops with a stated reason")
    p.set_defaults(func=_cmd_stage)

    p = sub.add_parser("preset", help="switch params.yaml to a preset (" + ", ".join(PRESETS) + ")")
    p.add_argument("name", choices=list(PRESETS))
    p.add_argument("--target", default=None, help="file to write (default: params.yaml at the repo root)")
    p.set_defaults(func=_cmd_preset)

    p = sub.add_parser("plan", help="print what a preset costs before it runs: per stage trainings, "
                                    "env-steps, evaluation episodes, LLM calls, estimated hours")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", choices=list(PRESETS), default=None, help="plan a preset")
    g.add_argument("--params", default="params.yaml", help="plan a params file (default: params.yaml)")
    p.add_argument("--cores", type=int, default=None, help="CPU cores of the machine (default: params machine.cores)")
    p.add_argument("--gpus", type=int, default=None, help="GPUs of the machine (default: params machine.gpus)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.add_argument("--check", default=None, metavar="DIR",
                   help="compare the plan with what a finished run under DIR (holding out/) recorded")
    p.set_defaults(func=_cmd_plan)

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
