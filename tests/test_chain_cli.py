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


def test_cli_help_has_examples_real_defaults_and_no_rst(capsys):
    for argv in (["-h"], ["run", "-h"], ["twin", "-h"], ["check", "-h"], ["keys", "-h"], ["index", "-h"]):
        with pytest.raises(SystemExit):
            cli.main(argv)
        out = capsys.readouterr().out
        assert "examples:" in out and "`" not in out, argv
    with pytest.raises(SystemExit):
        cli.main(["run", "-h"])
    out = " ".join(capsys.readouterr().out.split())
    assert "beside the params file's folder" in out and "$CAVILIB_RUNS" in out
    assert "DIR/index.md with --out" in out
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    from cavilib import __version__
    assert capsys.readouterr().out.strip() == f"cavilib {__version__}"


def test_cli_keys_prefix_prints_an_aligned_table(capsys):
    assert cli.main(["keys", "calibration.board"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["key", "type", "default", "meaning"]
    rows = lines[1:]
    assert rows and all(r.startswith("calibration.board.") for r in rows)
    col = lines[0].index("default")
    square = next(r for r in rows if r.startswith("calibration.board.square_mm "))
    assert square[col:].split()[0] == "5.0"
    assert cli.main(["keys"]) == 0
    every = capsys.readouterr().out.splitlines()
    assert max(len(r) for r in every) < 200  # long defaults shortened, meanings wrapped
    assert cli.main(["keys", "nosuchsection"]) == 2


def test_check_says_which_notebooks_run_and_refuses_no_inputs(tmp_path, capsys):
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "a.png").write_bytes(b"")
    empty = tmp_path / "empty.yaml"
    empty.write_text("condition: {name: x}\nsource: files\n")
    assert cli.main(["check", str(empty)]) == 2
    assert "no inputs are given" in capsys.readouterr().err
    some = tmp_path / "some.yaml"
    some.write_text("condition: {name: x}\nsource: files\n"
                    "calibration: {images: {cam1: 'c/*.png', cam2: 'c/*.png'}}\n"
                    "bubbles: {video: 'c/*.png'}\n")
    assert cli.main(["check", str(some)]) == 0
    out = capsys.readouterr().out
    assert "can run: 01, 05" in out
    assert "cannot run 02_dewarp_residuals.ipynb: needs dewarp.images" in out
    assert "cannot run 04_chordwise_distributions.ipynb: needs cavities.video" in out
    from cavilib.params import load
    steps = chain.runnable_steps(load(some))
    assert steps["01"] is None and steps["05"] is None and steps["03"] == "foil.video"
    assert "cavities.video" in steps["06"]
    tracks = tmp_path / "tracks.csv"
    tracks.write_text("bubble,x_c,area_mm2\n")
    some.write_text(some.read_text() + "rp: {tracks: tracks.csv}\n")
    assert chain.runnable_steps(load(some))["06"] is None
    assert set(chain.runnable_steps(load(ROOT / "params" / "ci.yaml")).values()) == {None}


@pytest.mark.parametrize("quiet", [True, False])
def test_chain_kernels_are_encrypted_and_not_interrupted_at_shutdown(tmp_path, quiet):
    """jupyter_client SIGINTs a kernel before shutting it down, which ipykernel can log as
    "ERROR | KeyboardInterrupt caught in kernel" after a successful run, and plain TCP makes the
    kernel warn "running over TCP without encryption"; the chain's kernels get CurveZMQ keys
    and are asked to shut down without the interrupt (the stock manager, for contrast, does both)."""
    import asyncio
    import signal

    from jupyter_client.manager import AsyncKernelManager
    base = chain._kernel_manager_class() if quiet else AsyncKernelManager
    sent = []

    class Recording(base):
        async def _async_signal_kernel(self, signum):
            sent.append(signum)
            await super()._async_signal_kernel(signum)

    async def run():
        km = Recording(kernel_name="python3")
        await km.start_kernel(cwd=str(tmp_path))
        kc = km.client()
        kc.start_channels()
        await kc.wait_for_ready(timeout=120)
        reply = await kc.execute_interactive("x = 6 * 7", timeout=120)
        kc.stop_channels()
        keyed = km.curve_publickey is not None
        await km.shutdown_kernel()
        return reply["content"]["status"], keyed

    status, keyed = asyncio.run(run())
    assert status == "ok"
    assert keyed == quiet
    assert (signal.SIGINT in sent) != quiet
