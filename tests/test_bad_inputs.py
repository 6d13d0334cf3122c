"""Bad inputs and faults (issue 17): each case is answered by a named CavilibError whose one-line
message says what, where and the fix; the command line exits non-zero without a traceback."""
import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest

from cavilib import aero, chain, cli, io, params, rp
from cavilib.errors import (ChainError, InputError, InterruptedRun, OutputError, ParamsError,
                            PhysicsError, StaleError)
from cavilib.stages._common import check_fresh, context

ROOT = Path(__file__).resolve().parent.parent
CI = ROOT / "params" / "ci.yaml"


def _single_line_error(capsys, code, expected_code=2):
    err = capsys.readouterr().err
    assert code == expected_code, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("cavilib: "), err
    assert "Traceback" not in err
    return lines[0]


# ---------------------------------------------------------------------------------------------
# params: the schema refuses what used to pass silently or blame the wrong key
# ---------------------------------------------------------------------------------------------

PARAMS_CASES = [
    ("velocity_inf", "condition: {name: x, velocity_m_s: .inf}\n",
     r"`condition.velocity_m_s`: inf is not a finite number"),
    ("sigma_ratio_nan", "condition: {name: x, sigma_ratio: .nan}\n",
     r"`condition.sigma_ratio`: nan is not a finite number"),
    ("image_size_non_positive", "twin: {image_size: [0, -400]}\n",
     r"`twin.image_size\[0\]`: 0 is out of range; expected >= 16"),
    ("fast_image_size_negative", "twin: {fast_image_size: [320, -2]}\n",
     r"`twin.fast_image_size\[1\]`: -2 is out of range"),
    ("empty_file", "", r"the params file is empty; .*params/ci.yaml"),
    ("only_comments", "# nothing here\n\n", r"the params file is empty"),
    ("duplicate_key", "seed: 1\nfoil: {chord_mm: 200}\nseed: 2\n",
     r"`seed` is given 2 times \(lines 1, 3\); keep one"),
    ("duplicate_nested_key", "condition:\n  name: x\n  name: y\n",
     r"`name` is given 2 times \(lines 2, 3\)"),
    ("name_escapes_out", "condition: {name: '../../escape'}\n",
     r"`condition.name`: '../../escape' is not a plain folder name"),
    ("name_with_separator", "condition: {name: 'a/b'}\n", r"`condition.name`: 'a/b'"),
    ("name_dotdot", "condition: {name: '..'}\n", r"`condition.name`: '..'"),
    ("models_out_of_table", "calibration: {models: [1, 9]}\n",
     r"`calibration.models\[1\]`: 9 is out of range; expected >= 1 and <= 8"),
    ("models_empty", "calibration: {models: []}\n", r"`calibration.models`: is empty"),
    ("integer_nan", "seed: .nan\n", r"`seed`: expected an integer"),
]


@pytest.mark.parametrize("text, match", [c[1:] for c in PARAMS_CASES],
                         ids=[c[0] for c in PARAMS_CASES])
def test_params_schema_refuses(tmp_path, capsys, text, match):
    f = tmp_path / "p.yaml"
    f.write_text(text)
    with pytest.raises(ParamsError, match=match) as err:
        params.load(f)
    assert str(f) in str(err.value) and "\n" not in str(err.value)
    line = _single_line_error(capsys, cli.main(["check", str(f)]))
    assert "p.yaml" in line


def test_valid_params_still_pass_and_overrides_are_checked(tmp_path):
    assert params.load(CI).condition.name == "ci"
    f = tmp_path / "p.yaml"
    f.write_text("condition: {name: my-run_2}\n")
    assert params.load(f).condition.name == "my-run_2"
    with pytest.raises(ParamsError, match="`condition.velocity_m_s`: inf is not a finite"):
        params.load(f, condition__velocity_m_s=float("inf"))
    f.write_text("seed: 1\nseed: 2\n")
    with pytest.raises(ParamsError, match="given 2 times"):
        params.load(f, twin__laser__n_frames=3)


def test_run_folder_stays_inside_out(tmp_path):
    p = params.load(CI)
    assert p.run_dir(tmp_path).parent == tmp_path


# ---------------------------------------------------------------------------------------------
# the command line: --only, --out, a disk that is full
# ---------------------------------------------------------------------------------------------

ONLY_CASES = [
    ("reversed_range", "03-01", r"--only 03-01: '03-01' runs backwards; write `01-03`"),
    ("three_part_range", "01-02-03", r"--only 01-02-03: '01-02-03' is not a range `first-last`"),
    ("unknown_in_range", "01-09", r"names unknown notebook '09'"),
    ("empty_part", "01,,02", r"is empty \(two commas in a row\?\)"),
    ("nothing", ",", r"selects no notebook"),
]


@pytest.mark.parametrize("only, match", [c[1:] for c in ONLY_CASES], ids=[c[0] for c in ONLY_CASES])
def test_only_is_checked(tmp_path, capsys, only, match):
    with pytest.raises(ParamsError, match=match):
        chain.select_steps(only)
    line = _single_line_error(capsys, cli.main(["run", str(CI), "--only", only,
                                                "--out", str(tmp_path)]))
    assert "rising range" in line
    assert not (tmp_path / "ci").exists()  # refused before anything was created


def test_only_accepts_lists_and_rising_ranges():
    assert [s.key for s in chain.select_steps("03-05")] == ["03", "04", "05"]
    assert [s.key for s in chain.select_steps("01,04-04")] == ["01", "04"]


def test_out_under_a_regular_file(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="a regular file is in the way"):
        chain.run_chain(CI, out=blocker / "runs", progress=None)
    line = _single_line_error(capsys, cli.main(["run", str(CI), "--out", str(blocker / "runs")]))
    assert str(blocker) in line and "--out" in line


def test_out_on_a_read_only_file_system(tmp_path, capsys, monkeypatch):
    # a read-only mount cannot be made without privileges: the kernel's answer is simulated
    real_open = open

    def ro_open(file, mode="r", *a, **k):
        if "w" in mode and str(file).startswith(str(tmp_path)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(file))
        return real_open(file, mode, *a, **k)

    monkeypatch.setattr("builtins.open", ro_open)
    with pytest.raises(OutputError, match="read-only: pass --out a writable folder"):
        chain.run_chain(CI, out=tmp_path, progress=None)
    line = _single_line_error(capsys, cli.main(["run", str(CI), "--out", str(tmp_path)]))
    assert "Read-only file system" in line


def test_disk_full_while_writing_a_result(tmp_path, monkeypatch):
    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    (tmp_path / "old.json").write_text('{"kept": true}\n')
    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(OutputError, match=r"old.json: cannot write: No space left on device; "
                                          r"the disk is full"):
        io.write_json(tmp_path / "old.json", {"a": 1})
    monkeypatch.undo()
    assert json.loads((tmp_path / "old.json").read_text()) == {"kept": True}
    assert [p.name for p in tmp_path.iterdir()] == ["old.json"]  # no temporary file left


def _notebook(path, source):
    nb = nbformat.v4.new_notebook()
    par = nbformat.v4.new_code_cell('params_path = ""\nruns_dir = ""')
    par.metadata["tags"] = ["parameters"]
    nb.cells = [par, nbformat.v4.new_code_cell(source)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)


def _fake_chain(monkeypatch, nbdir, sources):
    nbdir.mkdir(exist_ok=True)
    steps = []
    for k, (name, src) in enumerate(sources, 1):
        _notebook(nbdir / name, src)
        steps.append(chain.Step(f"{k:02d}", name, name, "-"))
    monkeypatch.setattr(chain, "NOTEBOOK_DIR", nbdir)
    monkeypatch.setattr(chain, "STEPS", tuple(steps))


def test_disk_full_during_a_notebook(tmp_path, capsys, monkeypatch):
    _fake_chain(monkeypatch, tmp_path / "nb", [("01_a.ipynb", "1")])
    import papermill

    def full(src, dst, **kw):
        Path(dst).write_text('{"cells": [')  # papermill's half-written autosave
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), dst)

    monkeypatch.setattr(papermill, "execute_notebook", full)
    line = _single_line_error(capsys, cli.main(["run", str(CI), "--out", str(tmp_path / "runs")]))
    assert "01_a.ipynb: cannot write: No space left on device" in line and "disk is full" in line
    run = tmp_path / "runs" / "ci"
    assert not (run / "01_a.ipynb").exists()          # never invalid JSON under the final name
    assert (run / "01_a.failed.ipynb").is_file()


def test_failing_notebook_kept_as_failed_never_under_final_name(tmp_path, monkeypatch):
    _fake_chain(monkeypatch, tmp_path / "nb", [("01_ok.ipynb", "x = 1"),
                                              ("02_bad.ipynb", "raise ValueError('no\\nboard')")])
    run = tmp_path / "runs" / "ci"
    run.mkdir(parents=True)
    (run / "02_bad.ipynb").write_text("{}")  # a previous run's notebook
    with pytest.raises(ChainError) as err:
        chain.run_chain(CI, out=tmp_path / "runs", progress=None)
    msg = str(err.value)
    assert "\n" not in msg and "ValueError: no board" in msg and "--only 02" in msg
    assert "02_bad.failed.ipynb" in msg
    assert (run / "01_ok.ipynb").is_file() and not (run / "02_bad.ipynb").exists()
    nb = nbformat.read(run / "02_bad.failed.ipynb", as_version=4)
    assert any(o.get("ename") == "ValueError" for c in nb.cells for o in c.get("outputs", []))
    assert not list(run.glob(".*running*"))
    mask = os.umask(0)
    os.umask(mask)
    assert (run / "01_ok.ipynb").stat().st_mode & 0o777 == 0o666 & ~mask


# ---------------------------------------------------------------------------------------------
# interrupts
# ---------------------------------------------------------------------------------------------

_RUNNER = textwrap.dedent("""
    import sys
    from pathlib import Path
    from cavilib import chain, cli
    chain.NOTEBOOK_DIR = Path(sys.argv[1])
    chain.STEPS = (chain.Step("01", "01_quick.ipynb", "quick", "-"),
                   chain.Step("02", "02_slow.ipynb", "slow", "-"),
                   chain.Step("03", "03_never.ipynb", "never", "-"))
    sys.exit(cli.main(["run", sys.argv[2], "--out", sys.argv[3]]))
""")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["SIGINT", "SIGTERM"])
def test_interrupt_one_line_kernel_down_no_partial_outputs(tmp_path, sig, code):
    nbdir = tmp_path / "nb"
    nbdir.mkdir()
    marker = tmp_path / "kernel.pid"
    _notebook(nbdir / "01_quick.ipynb", "x = 1")
    _notebook(nbdir / "02_slow.ipynb",
              f"import os, time\nopen({str(marker)!r} + '.tmp', 'w').write(str(os.getpid()))\n"
              f"os.replace({str(marker)!r} + '.tmp', {str(marker)!r})\ntime.sleep(300)")
    _notebook(nbdir / "03_never.ipynb", "x = 3")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", _RUNNER, str(nbdir), str(CI), str(tmp_path / "runs")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for _ in range(1200):  # the slow cell is running once its kernel wrote its pid
        if marker.is_file() or proc.poll() is not None:
            break
        time.sleep(0.1)
    assert marker.is_file(), proc.communicate()
    kernel_pid = int(marker.read_text())
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("cavilib")]
    assert lines == [f"cavilib: {sig.name}: interrupted in notebook 02 of condition ci; "
                     "01 is complete; rerun with `--only 02-03`"], err
    with pytest.raises(ProcessLookupError):
        os.kill(kernel_pid, 0)  # the kernel was shut down
    run = tmp_path / "runs" / "ci"
    assert sorted(p.name for p in run.iterdir() if p.is_file()) == ["01_quick.ipynb"]


def test_interrupt_message_names_what_is_complete():
    assert chain._span(["01", "02"]) == "01–02 are"
    assert chain._rerun_spec(["03", "04", "05", "06"]) == "03-06"
    assert chain._rerun_spec(["01", "03"]) == "01,03"
    assert InterruptedRun("x", exit_code=143).exit_code == 143


# ---------------------------------------------------------------------------------------------
# library functions
# ---------------------------------------------------------------------------------------------

def test_pressure_distribution_refuses_nan_angle():
    with pytest.raises(InputError, match=r"alpha_deg=nan is not finite.*condition.alpha_deg"):
        aero.pressure_distribution(alpha_deg=float("nan"))
    with pytest.raises(InputError, match="alpha_deg"):
        aero.pressure_distribution(alpha_deg=np.inf)


def test_rp_solve_refuses_an_endless_integration_at_once():
    with pytest.raises(PhysicsError, match=r"t_end=1000 s is .* times the bubble's time scale.*"
                                           r"give t_end <= "):
        rp.solve(3e-4, lambda t: 1e5, 1e3)
    # the bound follows the closed-form time scale R0 sqrt(rho / (p - pv))
    T = 3e-4 * np.sqrt(rp.Fluid().rho / (1e5 - rp.Fluid().p_vapour))
    r = rp.solve(3e-4, lambda t: 1e5, 20 * T)  # an equilibrium bubble stays at R0
    assert np.allclose(r.R, 3e-4, rtol=1e-6)
    with pytest.raises(PhysicsError):
        rp.solve(3e-4, lambda t: 1e5, 1.01 * rp.MAX_T_SCALED * T)


def _table():
    return pd.DataFrame({"bubble": np.arange(200), "x_c": np.linspace(0, 1, 200),
                         "area_mm2": np.linspace(1, 3, 200)})


def test_read_table_refuses_a_truncated_cavilib_csv(tmp_path):
    path = io.write_table(tmp_path / "t.csv", _table(), provenance={"stage": "test"})
    side = json.loads((tmp_path / "t.provenance.json").read_text())
    assert side["table"]["rows"] == 200 and side["provenance"]["stage"] == "test"
    pd.testing.assert_frame_equal(io.read_table(path), _table())
    data = path.read_bytes()
    for cut in (len(data) // 2, data.rfind(b"\n", 0, len(data) // 2) + 1):  # mid-line, at a line end
        path.write_bytes(data[:cut])
        with pytest.raises(InputError, match=r"t.csv: does not match its sidecar t.provenance.json "
                                             r"\(written with 200 rows\)"):
            io.read_table(path)


def test_read_table_refuses_a_ragged_foreign_csv(tmp_path):
    path = tmp_path / "theirs.csv"
    _table().to_csv(path, index=False)
    assert len(io.read_table(path)) == 200
    data = path.read_bytes()
    path.write_bytes(data[:data.rfind(b",")])  # cut inside the last row
    with pytest.raises(InputError, match=r"theirs.csv: the last line has 2 field\(s\) where the "
                                         r"header has 3: the file looks truncated"):
        io.read_table(path)
    path.write_bytes(b"")
    with pytest.raises(InputError, match="theirs.csv: the CSV file is empty"):
        io.read_table(path)


def test_read_table_refuses_a_truncated_parquet(tmp_path):
    path = io.write_table(tmp_path / "t.parquet", _table())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"t.parquet: cannot read as Parquet .*truncated or not a "
                                         r"Parquet file; re-run notebook 05") as err:
        io.read_table(path, produced_by="notebook 05")
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o002])
def test_result_files_honour_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        files = [io.write_json(tmp_path / "a.json", {"a": 1}),
                 io.write_table(tmp_path / "b.csv", _table()), tmp_path / "b.provenance.json",
                 io.write_table(tmp_path / "c.parquet", _table()),
                 io.write_npz(tmp_path / "d.npz", x=np.zeros(3))]
    finally:
        os.umask(old)
    for f in files:
        assert f.stat().st_mode & 0o777 == 0o666 & ~mask, f


def test_glob_of_folders_and_stray_files(tmp_path):
    for cam in ("cam1", "cam2"):
        (tmp_path / cam).mkdir()
    with pytest.raises(InputError, match=r"no image files .* as calibration images of cam1: it "
                                         r"matches only 2 folder\(s\); give a glob of the images"):
        io.list_frames(str(tmp_path / "*"), what="calibration images of cam1")
    for k in range(3):
        (tmp_path / "cam1" / f"{k}.png").write_bytes(b"x")
    (tmp_path / "cam1" / "notes.txt").write_text("pose 3 was blurred")
    # a folder means its images; notes.txt is not counted as an image
    assert [p.name for p in io.list_frames(str(tmp_path / "cam1"))] == ["0.png", "1.png", "2.png"]
    assert len(io.list_frames(str(tmp_path / "cam1" / "*"))) == 3
    with pytest.raises(InputError, match=r"1 other file\(s\) such as notes.txt"):
        io.list_frames(str(tmp_path / "cam1" / "*.txt"))


# ---------------------------------------------------------------------------------------------
# nothing stale: a stage refuses upstream results made from other params
# ---------------------------------------------------------------------------------------------

def test_upstream_made_from_other_params_is_refused(tmp_path):
    p = params.load(CI)
    ctx = context(p, str(tmp_path))
    for name, stage in (("calibration.json", "01_calibration_statistics"),
                        ("cavities.parquet", "04_chordwise_distributions")):
        prov = ctx.provenance(stage)
        if name.endswith(".json"):
            io.write_json(ctx.data / name, {}, provenance=prov)
        else:
            io.write_table(ctx.data / name, _table(), provenance=prov)
    check_fresh(ctx, ctx.data / "calibration.json", "01")           # same params: fine
    check_fresh(ctx, ctx.data / "cavities.parquet", "04")
    # a section notebook 01 does not use may change
    later = context(params.load(CI, rp__rtol=1e-5), str(tmp_path))
    check_fresh(later, later.data / "calibration.json", "01")
    # the board shapes notebook 01's results
    changed = context(params.load(CI, calibration__board__square_mm=6.0), str(tmp_path))
    with pytest.raises(StaleError, match=r"calibration.json: made by notebook 01 \(calibration\) "
                                         r"from other params \(changed since: `calibration`\); "
                                         r"rerun notebook 01 and the ones after it "
                                         r"\(cavilib run .*ci.yaml --only 01-06\)"):
        check_fresh(changed, changed.data / "calibration.json", "01")
    with pytest.raises(ChainError, match=r"cavities.parquet: made by notebook 04 .*`calibration`"):
        check_fresh(changed, changed.data / "cavities.parquet", "04")
    seg = context(params.load(CI, cavities__segment__min_area_px=
                              params.load(CI).cavities.segment.min_area_px + 7), str(tmp_path))
    check_fresh(seg, seg.data / "calibration.json", "01")           # 04's options: 01 still fresh
    with pytest.raises(StaleError, match=r"changed since: `cavities`"):
        check_fresh(seg, seg.data / "cavities.parquet", "04")


def test_stage_reader_refuses_stale_calibration(tmp_path):
    from cavilib.stages.calibration import load_selected
    ctx = context(params.load(CI), str(tmp_path))
    io.write_json(ctx.data / "calibration.json", {}, provenance=ctx.provenance("01_calibration_statistics"))
    stale = context(params.load(CI, seed=99), str(tmp_path))
    with pytest.raises(StaleError, match=r"changed since: `seed`"):
        load_selected(stale)
