"""Working in JupyterLab leaves the repository clean: saving a notebook through jupytext's
contents manager (what JupyterLab does on save and autosave) rewrites neither the .ipynb nor its
paired script, and committed outputs carry no machine paths."""
import asyncio
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))


def test_saving_in_jupyterlab_rewrites_neither_notebook_nor_script(tmp_path):
    import jupytext.async_contentsmanager as acm
    from jupyter_server.services.contents.largefilemanager import AsyncLargeFileManager
    (tmp_path / "notebooks").mkdir()
    shutil.copy(ROOT / "jupytext.toml", tmp_path)
    for nb in NOTEBOOKS:
        shutil.copy(nb, tmp_path / "notebooks")
        shutil.copy(nb.with_suffix(".py"), tmp_path / "notebooks")
    cm = acm.build_async_jupytext_contents_manager_class(AsyncLargeFileManager)(root_dir=str(tmp_path))

    async def save_all():
        for nb in NOTEBOOKS:
            model = await cm.get(f"notebooks/{nb.name}")
            await cm.save(model, f"notebooks/{nb.name}")

    asyncio.run(save_all())
    for nb in NOTEBOOKS:
        for path in (nb, nb.with_suffix(".py")):
            saved = (tmp_path / "notebooks" / path.name).read_bytes()
            assert saved == path.read_bytes(), f"saving {nb.name} in JupyterLab rewrites {path.name}"


def test_build_strips_machine_paths():
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from build_notebooks import strip_paths
    finally:
        sys.path.pop(0)
    text = f"wrote {ROOT}/runs/ci/figures/06_rp_area.png and {Path.home()}/x.yaml"
    out = strip_paths(text)
    assert out.startswith("wrote <repo>/runs/ci/figures/06_rp_area.png") and str(ROOT) not in out
    if str(Path.home()) != "/":
        assert "~/x.yaml" in out
    # nbval compares a stripped committed output with a fresh one: both sanitise alike
    import configparser
    import re
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "tests" / "nbval_sanitize.cfg")
    rx, rep = cfg["paths"]["regex"], cfg["paths"]["replace"]
    fresh = f"wrote {ROOT}/runs/ci/figures/06_rp_area.png"
    assert re.sub(rx, rep, out.split(" and ")[0]) == re.sub(rx, rep, fresh) == f"wrote {rep}"


def test_lab_working_copies_point_at_the_same_params_and_are_kept(tmp_path):
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from lab import working_copies
    finally:
        sys.path.pop(0)
    import nbformat
    dest, made = working_copies(tmp_path / "runs" / "notebooks")
    assert sorted(p.name for p in made) == [p.name for p in NOTEBOOKS]
    for copy in made:
        nb = nbformat.read(copy, as_version=4)
        assert "jupytext" not in nb.metadata           # not paired: no script is written beside it
        cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
        ref = next(c for c in nbformat.read(ROOT / "notebooks" / copy.name, as_version=4).cells
                   if "parameters" in c.metadata.get("tags", []))
        rel = lambda src: src.split('params_path: str = "')[1].split('"')[0]   # noqa: E731
        assert (dest / rel(cell.source)).resolve() == (ROOT / "notebooks" / rel(ref.source)).resolve()
    made[0].write_text(made[0].read_text().replace("Single bubbles", "My bubbles"))
    edited = made[0].read_text()
    _, again = working_copies(dest)
    assert again == [] and made[0].read_text() == edited   # a researcher's copy is never overwritten


def test_committed_outputs_carry_no_machine_paths():
    import json
    import re

    import nbformat
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        text = json.dumps([c.get("outputs", []) for c in nb.cells])
        found = re.findall(r"(?:/work|/home|/root|/tmp|/Users)/[^\"\s\\]{0,60}", text)
        assert not found, f"{path.name}: machine paths in outputs {found[:3]}; rebuild with make notebooks"
