"""Build the chain's notebooks from their jupytext scripts and execute them at ci.yaml size.

    python tools/build_notebooks.py [01 02 ...]

Each ``notebooks/NN_*.py`` (py:percent, the reviewable source) becomes ``NN_*.ipynb`` with fresh
outputs, which nbval then checks in CI (cells marked ``# NBVAL_CHECK_OUTPUT``). Outputs are kept
small: images are stored as PNG at the notebook's figure dpi.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import jupytext
import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NB_DIR = ROOT / "notebooks"


def build(script: Path, *, execute: bool = True) -> Path:
    nb = jupytext.read(script)
    nb.metadata["jupytext"] = {"formats": "ipynb,py:percent"}
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3 (cavilib)", "language": "python"}
    if execute:
        t0 = time.perf_counter()
        NotebookClient(nb, timeout=3600, kernel_name="python3",
                       resources={"metadata": {"path": str(NB_DIR)}}).execute()
        print(f"{script.name}: executed in {time.perf_counter() - t0:.0f} s")
    for cell in nb.cells:
        cell.metadata.pop("execution", None)
    out = script.with_suffix(".ipynb")
    nbformat.write(nb, out)
    return out


def main(argv):
    keys = argv[1:]
    scripts = sorted(NB_DIR.glob("[0-9][0-9]_*.py"))
    if keys:
        scripts = [s for s in scripts if s.name[:2] in keys]
    for s in scripts:
        build(s)


if __name__ == "__main__":
    main(sys.argv)
