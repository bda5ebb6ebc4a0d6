"""Write notebooks/baselines_classical.ipynb (thin: parameters, one call to the stage, displays).

Same layout as scripts/make_notebooks.py (stable cell ids, a ``parameters``-tagged cell), so the
notebook can move into that script's SPECS without changing a byte of its first three cells.

    python scripts/make_notebook_baselines_classical.py
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

ROOT = Path(__file__).resolve().parents[1]
NAME = "baselines_classical"

TITLE = "Classical baselines: Social Force and ORCA"
TEXT = ("Evaluates the classical robot policies (SF, ORCA) in both settings (with and without "
        "human randomisation) on the `test` seed manifest with CrowdNav++'s test protocol, and "
        "writes the per-episode table (`episodes.csv`), the summary (`summary.csv`, "
        "`summary.md`), `metrics.json` and a few animations (`gifs/`). These are the SF and ORCA "
        "rows of the paper's main table; metric definitions are in `evonav/sim/metrics.py`.")

SHOW = [
    "import pandas as pd\n"
    "from evonav.sim.metrics import format_summary\n\n"
    "summary = pd.read_csv(result['files']['summary'])\n"
    "format_summary(summary)",
    "episodes = pd.read_csv(result['files']['episodes'])\n"
    "episodes.groupby(['setting', 'policy'])['outcome'].value_counts().unstack(fill_value=0)",
    "from IPython.display import Image, display\n\n"
    "for path in result['gifs'][:1]:\n"
    "    print(path)\n"
    "    display(Image(filename=path))",
]


def build() -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    cells = [
        new_markdown_cell(f"# {TITLE}\n\n{TEXT}\n\n"
                          f"Run by DVC through papermill (stage `{NAME}`), or by hand in JupyterLab. "
                          f"The same work runs without Jupyter as `evonav stage {NAME}`."),
        new_code_cell(f'params_path = "params.yaml"\noutdir = "out/{NAME}"'),
        new_code_cell(
            "from evonav.params import load_params\n"
            f"from evonav.stages import {NAME} as stage\n\n"
            "params = load_params(params_path)\n"
            "result = stage.run(params, outdir)"
        ),
    ]
    cells[1].metadata["tags"] = ["parameters"]
    cells += [new_code_cell(src) for src in SHOW]
    for i, cell in enumerate(cells):
        cell.id = f"{NAME}-{i}"
    nb.cells = cells
    return nb


def main() -> None:
    path = ROOT / "notebooks" / f"{NAME}.ipynb"
    nbformat.write(build(), path)
    print(f"wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
