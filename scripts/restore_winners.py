"""Put a results folder's committed search winners back where the final stages read them, so
the final rows of a half can run on a machine that does not hold the searches' ``out/``:

    python scripts/restore_winners.py docs/results/<name> RUN_ROOT --settings random
    cd RUN_ROOT && bash scripts/run.sh repro -s baselines_learned final_evonav@random ...

``winner_<stage>_<setting>.py`` -> ``RUN_ROOT/out/<stage>/<setting>/best/reward.py`` (the files
``final_eval.methods`` name: ``stage3``, ``eureka``, ``card``). ``dvc repro -s`` (``--single-item``)
then runs only the named stages, without re-running the searches whose outputs DVC does not
find. Each final row records its reward's digest, so the rows trace to the committed winner.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from snapshot_results import WINNERS  # noqa: E402


def restore(folder: Path, run_root: Path, settings: list[str]) -> list[Path]:
    """Copy every winner of ``settings`` the folder holds; refuses when one is missing."""
    done = []
    for s in settings:
        for st, pat in WINNERS.items():
            src = folder / f"winner_{st}_{s}.py"
            if not src.is_file():
                raise FileNotFoundError(f"{src}: no committed winner of {st} in {s}")
            dst = run_root / "out" / pat.format(s=s)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
            done.append(dst)
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("run_root", type=Path)
    ap.add_argument("--settings", nargs="+", required=True)
    a = ap.parse_args(argv)
    for p in restore(a.folder, a.run_root, a.settings):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
