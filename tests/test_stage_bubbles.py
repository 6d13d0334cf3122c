"""Stage 05 on a small twin: tracking against true identities, the fast-stereo scale fit."""
import numpy as np
import pandas as pd
import pytest

from cavilib.errors import ChainError, InputError, ParamsError
from cavilib.io import write_table
from cavilib.params import load
from cavilib.stages import bubbles as stage
from cavilib.stages._common import context
from cavilib.synth.fastcam import stereo_cavities_standin


@pytest.fixture(scope="module")
def run05(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    p = load("params/ci.yaml", twin__bubbles__n_frames=16, twin__bubbles__n_fast_frames=160)
    ctx = context(p, str(runs))
    # stage 04 stand-in: the true cavities of the stereo instants with stereo-like errors
    write_table(ctx.data / "cavities.parquet", stereo_cavities_standin(p, twin_dir=ctx.twin))
    return ctx, stage.run(ctx)


def test_outputs_written(run05):
    ctx, r = run05
    for name in ("detections.parquet", "tracks.parquet", "bubble_features.csv",
                 "05_summary.json", "bubble_pairs.parquet"):
        assert (ctx.data / name).is_file()
    s = r.summary
    assert set(s["n_excluded"]) >= {"merge", "split", "short"}
    assert {"coefficient", "scatter_pct"} <= set(s["scale_fit"])
    tr = pd.read_parquet(ctx.data / "tracks.parquet")
    assert {"area_mm2", "x_c", "t_s", "bubble", "kind", "interpolated"} <= set(tr.columns)
    assert s["n_single_bubbles"] == len(r.features) >= 3


def test_tracking_against_truth(run05):
    _, r = run05
    t = r.summary["tracking"]
    # isolated true bubbles (never touching another in the image): measured 0.93 here
    assert t["completeness"] >= 0.9
    assert t["purity"] >= 0.95
    # the single bubbles kept for the features are followed whole
    assert r.summary["tracking_single"]["completeness"] >= 0.95


def test_scale_fit_recovers_true_ratio(run05):
    _, r = run05
    sf = r.summary["scale_fit"]
    # fitted mm2/px vs true area / detected px of isolated single bubbles: within 8 %
    assert abs(sf["truth_median_error_pct"]) < 8.0
    assert sf["scatter_pct"] < 20.0
    assert r.summary["position_fit"]["truth_rms_x_c"] < 0.005     # < 1 mm of chord
    assert r.summary["pairing"]["n_pairs"] >= 50


def test_max_area_feature_close_to_truth(run05):
    _, r = run05
    assert r.summary["feature_error"]["max_area_mm2"] < 15.0
    assert r.summary["feature_error"]["speed_m_s"] < 10.0


def test_fit_scale_recovers_known_polynomial():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 300, 200), rng.uniform(0, 200, 200)
    k = 0.15 * np.exp(0.1 * (x - 150) / 150)
    a_px = rng.uniform(20, 200, 200)
    pairs = pd.DataFrame({"x_px": x, "y_px": y, "area_px": a_px,
                          "area_mm2": a_px * k * (1 + 0.02 * rng.standard_normal(200))})
    pairs.loc[:9, "area_mm2"] *= 3.0                            # outliers (agglomerates)
    f = stage.fit_scale(pairs, degree=1, centre_px=(150.0, 100.0), norm_px=150.0)
    assert f.coefficient_mm2_px == pytest.approx(0.15, rel=0.01)
    assert np.allclose(f.mm2_per_px(x, y), k, rtol=0.02)
    assert f.scatter_pct < 3.0


def test_bad_inputs(tmp_path, run05):
    ctx0, r = run05
    p = load("params/ci.yaml")
    ctx = context(p, str(tmp_path))
    with pytest.raises(ChainError, match="notebook 04"):
        stage.read_cavities(ctx)
    with pytest.raises(InputError, match="too few"):
        stage.fit_scale(r.pairs.head(3))
    with pytest.raises(InputError, match="columns"):
        stage.fit_scale(pd.DataFrame({"x_px": [1.0]}))
    files = load("params/ci.yaml", source="files")
    with pytest.raises(ParamsError, match="bubbles.video"):
        stage.fast_source(context(files, str(tmp_path)))
    # stereo frames that never coincide with a fast frame
    bad = load("params/ci.yaml", bubbles__stereo_offset=3)
    cav = pd.read_parquet(ctx0.data / "cavities.parquet")
    with pytest.raises(InputError, match="stereo_every"):
        stage.pair_with_stereo(r.detections[r.detections["frame"] % 10 == 0], cav, bad)
