"""The chain runner and the command line: progress, failing notebooks, params errors."""
from pathlib import Path

import nbformat
import pytest

from cavilib import chain, cli
from cavilib.errors import ChainError

ROOT = Path(__file__).resolve().parent.parent


def _notebook(path, source):
    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell('params_path: str = ""  # params\nruns_dir: str = ""  # runs')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, nbformat.v4.new_code_cell(source)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)


def test_failing_notebook_names_notebook_cell_and_error(tmp_path, monkeypatch):
    nbdir = tmp_path / "notebooks"
    nbdir.mkdir()
    _notebook(nbdir / "01_ok.ipynb", "print('ok', params_path)")
    _notebook(nbdir / "02_bad.ipynb", "x = 1\nraise ValueError('the board was not found')")
    monkeypatch.setattr(chain, "NOTEBOOK_DIR", nbdir)
    monkeypatch.setattr(chain, "STEPS", (chain.Step("01", "01_ok.ipynb", "ok", "-"),
                                         chain.Step("02", "02_bad.ipynb", "bad", "-")))
    lines = []
    with pytest.raises(ChainError) as err:
        chain.run_chain(ROOT / "params" / "ci.yaml", out=tmp_path / "runs", progress=lines.append)
    msg = str(err.value)
    assert "02_bad.ipynb failed in cell" in msg and "`x = 1`" in msg
    assert "ValueError: the board was not found" in msg
    assert (tmp_path / "runs" / "ci" / "01_ok.ipynb").is_file()
    assert lines[0].startswith("[1/2] 01_ok.ipynb") and any("done in" in ln for ln in lines)


def test_cli_check_and_errors(tmp_path, capsys):
    assert cli.main(["check", str(ROOT / "params" / "ci.yaml")]) == 0
    assert "ok (condition ci" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("foil: {chord: 200}\n")
    assert cli.main(["check", str(bad)]) == 2
    assert "`foil.chord`: unknown key; did you mean `foil.chord_mm`?" in capsys.readouterr().err
    assert cli.main(["run", str(ROOT / "params" / "ci.yaml"), "--only", "07"]) == 2
    assert "unknown notebook '07'" in capsys.readouterr().err


def test_cli_keys_lists_documented_keys(capsys):
    assert cli.main(["keys"]) == 0
    out = capsys.readouterr().out
    assert "calibration.board.square_mm" in out and "square size [mm]" in out


def test_index_links_notebooks_and_names_paper_figures(tmp_path):
    from cavilib.report import write_index
    run = tmp_path / "A"
    (run / "figures").mkdir(parents=True)
    (run / "01_calibration_statistics.ipynb").write_text("{}")
    (run / "figures" / "04_chordwise.png").write_bytes(b"png")
    text = write_index(tmp_path).read_text()
    assert "[01_calibration_statistics.ipynb](A/01_calibration_statistics.ipynb)" in text
    assert "| [04_chordwise.png](A/figures/04_chordwise.png) | Fig. 9 (" in text
