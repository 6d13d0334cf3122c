"""params: every shipped file validates; mistakes name the file and the key path."""
from pathlib import Path

import pytest

from cavilib import params
from cavilib.errors import ParamsError

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", ["condition_A", "condition_B", "condition_C", "ci"])
def test_shipped_params_validate(name):
    p = params.load(ROOT / "params" / f"{name}.yaml")
    assert p.condition.velocity_m_s == 8.0 and p.condition.alpha_deg == 0.0
    assert p.condition.sigma_vi == 0.66
    assert p.sha256 and len(p.sha256) == 64


def test_table1_ratios():
    ratios = {n: params.load(ROOT / "params" / f"condition_{n}.yaml").condition.sigma_ratio
              for n in "ABC"}
    assert ratios == {"A": 0.97, "B": 0.93, "C": 0.89}


def _write(tmp_path, text):
    f = tmp_path / "p.yaml"
    f.write_text(text)
    return f


def test_unknown_key_suggests(tmp_path):
    f = _write(tmp_path, "calibration:\n  board: {squre_mm: 5}\n")
    with pytest.raises(ParamsError, match=r"p.yaml: `calibration.board.squre_mm`: unknown key; did you mean `calibration.board.square_mm`"):
        params.load(f)


def test_out_of_range(tmp_path):
    f = _write(tmp_path, "calibration:\n  board: {square_mm: -1}\n")
    with pytest.raises(ParamsError, match=r"`calibration.board.square_mm`: -1.0 is out of range; expected > 0"):
        params.load(f)


def test_wrong_type_and_choices(tmp_path):
    with pytest.raises(ParamsError, match=r"`twin.laser.n_frames`: expected an integer"):
        params.load(_write(tmp_path, "twin: {laser: {n_frames: many}}\n"))
    with pytest.raises(ParamsError, match=r"`executor.kind`: 'gpu' is not one of"):
        params.load(_write(tmp_path, "executor: {kind: gpu}\n"))
    with pytest.raises(ParamsError, match=r"`twin.image_size`: expected a list of 2 values"):
        params.load(_write(tmp_path, "twin: {image_size: [640]}\n"))


def test_missing_file_and_glob(tmp_path):
    with pytest.raises(ParamsError, match="params file not found"):
        params.load(tmp_path / "nope.yaml")
    f = _write(tmp_path, "calibration:\n  images: {cam1: 'missing/*.png', cam2: 'x/*.png'}\n")
    with pytest.raises(ParamsError, match=r"`calibration.images.cam1`: no file matches 'missing/\*.png'"):
        params.load(f)


def test_globs_resolve_relative_to_the_file(tmp_path):
    (tmp_path / "imgs").mkdir()
    (tmp_path / "imgs" / "a.png").write_bytes(b"x")
    f = _write(tmp_path, "calibration:\n  images: {cam1: 'imgs/*.png', cam2: 'imgs/*.png'}\n")
    p = params.load(f)
    assert p.calibration.images["cam1"] == str(tmp_path / "imgs" / "*.png")


def test_overrides_are_validated(tmp_path):
    f = _write(tmp_path, "seed: 3\n")
    assert params.load(f, twin__laser__n_frames=12).twin.laser.n_frames == 12
    with pytest.raises(ParamsError, match="twin.laser.n_frames"):
        params.load(f, twin__laser__n_frames=0)


def test_keys_table_lists_every_section():
    keys = [r[0] for r in params.keys_table()]
    for k in ("calibration.board.square_mm", "dewarp.method", "foil.matching.epipolar_tol_px",
              "cavities.segment.sam.encoder", "bubbles.tracking.memory", "executor.address"):
        assert k in keys


def test_bad_yaml(tmp_path):
    with pytest.raises(ParamsError, match="not valid YAML"):
        params.load(_write(tmp_path, "a: [1, 2\n"))
