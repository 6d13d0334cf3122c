"""``make lab``: JupyterLab on working copies of the notebooks, so that running them leaves git clean.

    python tools/lab.py [--copies-only] [jupyter lab options]

The committed ``notebooks/NN_*.ipynb`` are the reference: paired with their jupytext scripts,
with the outputs CI checks. Running one in JupyterLab would rewrite its outputs (autosave), so
``make lab`` opens JupyterLab on *working copies* in ``runs/notebooks/`` (git ignores ``runs/``):

- a copy is made for each notebook that has none yet; an existing copy is yours and is kept
  (delete it to get a fresh one after ``git pull``);
- a copy's ``params_path`` points at the same params file as the reference (``params/ci.yaml``,
  relative to the copy), its results go to the run folder as usual (``runs/<condition>/``, or
  ``runs_dir`` / ``$CAVILIB_RUNS``), and it is not paired with a script;
- the server's root is the repository, so ``notebooks/``, ``params/`` and the executed
  notebooks of ``cavilib run`` (``runs/<condition>/NN_*.ipynb``) are one click away. Editing
  ``notebooks/`` itself is the way to change a notebook for everyone (its script follows).

As root (containers) ``--allow-root`` is added.
"""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parent.parent
NB_DIR = ROOT / "notebooks"
_PARAMS_LINE = re.compile(r'^(params_path: str = )"([^"]*)"', re.M)


def working_copies(dest: Path | None = None) -> tuple[Path, list[Path]]:
    """Make the missing working copies of ``notebooks/NN_*.ipynb`` in ``dest`` (default
    ``runs/notebooks/``); return the folder and the copies made."""
    dest = Path(dest) if dest is not None else ROOT / "runs" / "notebooks"
    dest.mkdir(parents=True, exist_ok=True)
    made = []
    for src in sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb")):
        out = dest / src.name
        if out.exists():
            continue
        nb = nbformat.read(src, as_version=4)
        nb.metadata.pop("jupytext", None)   # a copy has no paired script
        for cell in nb.cells:
            if "parameters" in cell.metadata.get("tags", []):
                def _rel(m):
                    target = (NB_DIR / m.group(2)).resolve()
                    return f'{m.group(1)}"{os.path.relpath(target, dest.resolve())}"'
                cell.source = _PARAMS_LINE.sub(_rel, cell.source)
        nbformat.write(nb, out)
        made.append(out)
    return dest, made


def main(argv: list[str]) -> int:
    copies_only = "--copies-only" in argv
    extra = [a for a in argv if a != "--copies-only"]
    dest, made = working_copies()
    rel = dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest
    print(f"working copies of the notebooks: {rel}/ ({len(made)} new; existing copies kept)")
    if copies_only:
        return 0
    cmd = [sys.executable, "-m", "jupyter", "lab", f"--ServerApp.root_dir={ROOT}",
           f"--ServerApp.default_url=/lab/tree/{rel}"]
    if hasattr(os, "getuid") and os.getuid() == 0:
        cmd.append("--allow-root")
    os.execv(sys.executable, cmd + extra)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
