"""io: atomic writes keep old results on failure; provenance; frame sources and their errors."""
import json

import numpy as np
import pandas as pd
import pytest

from cavilib import io, params
from cavilib.errors import InputError


def test_atomic_write_leaves_previous_file_on_failure(tmp_path):
    target = tmp_path / "r.json"
    io.write_json(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with io.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_json_npz_table_roundtrip_with_provenance(tmp_path):
    prov = io.provenance(None, inputs=[], stage="test")
    io.write_json(tmp_path / "s.json", {"x": np.float64(1.5), "nan": float("nan")}, provenance=prov)
    d = io.read_json(tmp_path / "s.json")
    assert d["x"] == 1.5 and d["nan"] is None and "versions" in d["provenance"]
    io.write_npz(tmp_path / "a.npz", provenance=prov, points=np.ones((3, 3)))
    z = io.read_npz(tmp_path / "a.npz", required=["points"])
    assert z["points"].shape == (3, 3)
    with pytest.raises(InputError, match="missing key"):
        io.read_npz(tmp_path / "a.npz", required=["area_mm2"])
    df = pd.DataFrame({"frame": [0, 1], "area_mm2": [1.0, 2.0]})
    io.write_table(tmp_path / "t.parquet", df, provenance=prov)
    pd.testing.assert_frame_equal(io.read_table(tmp_path / "t.parquet"), df)


def test_provenance_records_params_and_inputs(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("seed: 5\n")
    p = params.load(f)
    prov = io.provenance(p, inputs=[f], stage="x")
    assert prov["params_sha256"] == p.sha256 and prov["seed"] == 5
    assert prov["inputs"][str(f)] == io.file_sha256(f)


def test_frame_source_folder_and_errors(tmp_path):
    imgs = [np.full((8, 10), i, np.uint8) for i in range(5)]
    io.write_frames(tmp_path / "v", imgs)
    src = io.open_frames(str(tmp_path / "v" / "*.png"))
    assert len(src) == 5 and src[3][0, 0] == 3
    chunks = list(src.chunks(2))
    assert [c[0] for c in chunks] == [0, 2, 4] and chunks[-1][1].shape == (1, 8, 10)
    (tmp_path / "v" / "00002.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="00002.png: cannot decode"):
        src[2]
    with pytest.raises(InputError, match="no frames match"):
        io.open_frames(str(tmp_path / "none" / "*.png"))
    with pytest.raises(InputError, match="image file not found"):
        io.read_image(tmp_path / "missing.png")


def test_source_date_epoch_makes_results_byte_identical(tmp_path, monkeypatch):
    """With SOURCE_DATE_EPOCH, the same content written twice gives the same bytes (the written
    time is the epoch's, as reproducible builds do); a bad value is named."""
    from cavilib.errors import InputError as _InputError
    from cavilib.io import provenance, write_json
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    a = write_json(tmp_path / "a.json", {"x": 1.5}, provenance=provenance(stage="t"))
    b = write_json(tmp_path / "b.json", {"x": 1.5}, provenance=provenance(stage="t"))
    assert a.read_bytes() == b.read_bytes()
    assert "2023-11-14T22:13:20+00:00" in a.read_text()
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(_InputError, match="SOURCE_DATE_EPOCH"):
        provenance(stage="t")
