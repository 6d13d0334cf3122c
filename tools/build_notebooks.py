"""Build the chain's notebooks from their jupytext scripts and execute them at ci.yaml size.

    python tools/build_notebooks.py [01 02 ...]

Each ``notebooks/NN_*.py`` (py:percent, the reviewable source) becomes ``NN_*.ipynb`` with fresh
outputs, which nbval then checks in CI (cells marked ``# NBVAL_CHECK_OUTPUT``). Outputs are kept
small: images are stored as PNG at the notebook's figure dpi. Machine paths are stripped from the
outputs: the checkout becomes ``<repo>`` and the home folder ``~`` (tests/nbval_sanitize.cfg
treats ``<repo>/runs/...`` like any absolute path).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import jupytext
import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NB_DIR = ROOT / "notebooks"


def strip_paths(text: str) -> str:
    """``text`` with the checkout's path replaced by ``<repo>`` and the home folder by ``~``."""
    text = text.replace(str(ROOT), "<repo>")
    home = os.path.expanduser("~")
    return text.replace(home + "/", "~/") if len(home) > 1 else text


def _strip_outputs(nb) -> None:
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if "text" in out:
                out["text"] = strip_paths(out["text"])
            for mime, value in out.get("data", {}).items():
                if mime.startswith("text/") or mime == "application/json":
                    out["data"][mime] = strip_paths(value) if isinstance(value, str) else value
            if "traceback" in out:
                out["traceback"] = [strip_paths(t) for t in out["traceback"]]
            if "evalue" in out:
                out["evalue"] = strip_paths(out["evalue"])


def build(script: Path, *, execute: bool = True) -> Path:
    nb = jupytext.read(script)
    # the filter keeps JupyterLab's jupytext from adding a `text_representation` block (with its
    # own version) to the scripts' header on every save: a saved notebook leaves git clean
    nb.metadata["jupytext"] = {"formats": "ipynb,py:percent",
                               "notebook_metadata_filter": "-jupytext.text_representation"}
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3 (cavilib)", "language": "python"}
    if execute:
        t0 = time.perf_counter()
        NotebookClient(nb, timeout=3600, kernel_name="python3",
                       resources={"metadata": {"path": str(NB_DIR)}}).execute()
        print(f"{script.name}: executed in {time.perf_counter() - t0:.0f} s")
    _strip_outputs(nb)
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
