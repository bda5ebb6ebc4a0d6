"""Copy the overview stage's main figure to docs/figures/overview.png (the README's figure).

    python scripts/refresh_overview_figure.py [--from out/overview] [--allow-smoke]

out/ is not in git, so the README shows this copy. A smoke run's figure is refused unless
--allow-smoke is given (its title is labelled SMOKE RUN either way).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--from", dest="src", default=str(ROOT / "out" / "overview"))
    ap.add_argument("--to", default=str(ROOT / "docs" / "figures" / "overview.png"))
    ap.add_argument("--allow-smoke", action="store_true")
    a = ap.parse_args(argv)
    src = Path(a.src)
    fig, rec = src / "overview.png", src / "run.json"
    if not fig.is_file() or not rec.is_file():
        print(f"no {fig} (or its run.json): run `dvc repro overview` first", file=sys.stderr)
        return 1
    run = json.loads(rec.read_text())
    preset = str((run.get("extra") or {}).get("facts", {}).get("preset") or run.get("preset"))
    if run.get("status") != "ok":
        print(f"{rec}: status {run.get('status')!r}; not copying", file=sys.stderr)
        return 1
    if "smoke" in preset and not a.allow_smoke:
        print(f"{fig} is from a smoke run (preset {preset!r}); pass --allow-smoke to copy it anyway",
              file=sys.stderr)
        return 1
    dst = Path(a.to)
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(fig, dst)
    print(f"copied {fig} ({preset} preset) -> {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
