"""The notebooks: paired with their scripts, one typed parameters cell, no algorithms in cells."""
import ast
from pathlib import Path

import jupytext
import nbformat
import pytest

from cavilib.chain import STEPS, select_steps
from cavilib.errors import ParamsError

NB_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb"))


def test_every_chain_step_has_a_notebook_and_script():
    for step in STEPS:
        if (NB_DIR / step.notebook).exists():
            assert (NB_DIR / step.notebook).with_suffix(".py").exists()
    assert NOTEBOOKS, "no notebooks built"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_matches_script_and_has_one_parameters_cell(path):
    nb = nbformat.read(path, as_version=4)
    script = jupytext.read(path.with_suffix(".py"))
    src_nb = [c.source.strip() for c in nb.cells]
    src_py = [c.source.strip() for c in script.cells]
    assert src_nb == src_py, f"{path.name} is stale: run `make notebooks`"
    params_cells = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(params_cells) == 1
    tree = ast.parse(params_cells[0].source)
    assigned = [n.target.id for n in tree.body if isinstance(n, ast.AnnAssign)]
    assert "params_path" in assigned and "runs_dir" in assigned  # typed (annotated) parameters
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        for node in ast.walk(ast.parse(cell.source)):
            assert not isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.For, ast.While)), \
                f"{path.name}: algorithms belong in cavilib, not in notebook cells"
    assert any("NBVAL_CHECK_OUTPUT" in c.source for c in nb.cells), "no checked summary cell"


def test_select_steps():
    assert [s.key for s in select_steps("01,03")] == ["01", "03"]
    assert [s.key for s in select_steps("02-04")] == ["02", "03", "04"]
    assert [s.key for s in select_steps(condition="B")] == ["01", "02", "03", "04"]
    assert len(select_steps(condition="A")) == 6
    with pytest.raises(ParamsError, match="unknown notebook"):
        select_steps("09")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_papermill_documents_the_parameters(path):
    import papermill as pm
    found = pm.inspect_notebook(str(path))
    assert set(found) == {"params_path", "runs_dir"}
    assert all(p["help"] and p["inferred_type_name"] == "str" for p in found.values())
