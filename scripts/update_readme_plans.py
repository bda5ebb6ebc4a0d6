"""Rewrite the printed plans in README.md ("What a preset costs") from `evonav plan --preset P`.

    .venv/bin/python scripts/update_readme_plans.py          # rewrite in place
    .venv/bin/python scripts/update_readme_plans.py --check  # exit 1 if README.md is stale

Each block is the table and the "estimated end to end" line of the plan, in the fenced block that
follows the line naming ``evonav plan --preset <name>``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evonav.params import load_preset  # noqa: E402
from evonav.report.plan import build_plan  # noqa: E402
from evonav.report.plan_model import Machine  # noqa: E402
from evonav.report.plan_rates import Rates  # noqa: E402
from evonav.report.plan_render import render  # noqa: E402

PRESETS = ("laptop", "paper")


def plan_block(name: str) -> str:
    """The table and total lines of ``evonav plan --preset name``."""
    p = load_preset(name)
    rates, machine = Rates.load(), Machine.from_params(p)
    text = render(p, build_plan(p, rates, machine), rates, machine, f"presets/{name}.yaml")
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("stage "))
    j = next(k for k, line in enumerate(lines) if line.startswith("estimated end to end"))
    return "\n".join(lines[i:j + 1])


def updated(readme: str) -> str:
    for name in PRESETS:
        pat = re.compile(r"(`evonav plan --preset " + name + r"`[^\n]*\n(?:[^\n]*\n)*?\n```\n)(.*?)(\n```)",
                         re.S)
        readme, n = pat.subn(lambda m: m.group(1) + plan_block(name) + m.group(3), readme, count=1)
        if n != 1:
            raise SystemExit(f"README.md: no plan block for preset {name}")
    return readme


def main(argv: list[str]) -> int:
    path = ROOT / "README.md"
    old = path.read_text()
    new = updated(old)
    if "--check" in argv:
        return 0 if new == old else 1
    path.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
