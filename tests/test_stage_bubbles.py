"""Stage 05 on a small twin: tracking against true identities, the fast-stereo scale fit."""
import numpy as np
import pandas as pd
import pytest

from cavilib.errors import ChainError, InputError, ParamsError
from cavilib.fastscale import fit_scale, pair_with_stereo
from cavilib.io import write_table
from cavilib.params import load
from cavilib.stages import bubbles as stage
from cavilib.stages._common import context
from cavilib.synth import score
from cavilib.synth.fastcam import stereo_cavities_standin


@pytest.fixture(scope="module")
def run05(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    # 300 fast frames (27 ms): three bubble lives, so that whole lives are seen
    p = load("params/ci.yaml", twin__bubbles__n_frames=30, twin__bubbles__n_fast_frames=300)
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
    s = r.summary
    t = s["tracking"]
    # isolated true bubbles (never within the segmenter's bridging gap of another): 0.986
    assert t["completeness"] >= 0.95
    assert t["purity"] >= 0.98
    assert s["tracking_isolated_2px"]["completeness"] >= 0.9
    # the single bubbles kept for the features are followed whole, without switches (0 here)
    assert s["tracking_single"]["completeness"] >= 0.95
    assert s["tracking_single"]["id_switch_pct"] <= 5.0
    assert s["n_single_bubbles"] >= 8                             # 16 here
    # the truth's visible life starts at the measured detection limit, above min_area_px
    assert s["detection_limit_px"] >= 6


def test_scale_fit_recovers_true_ratio(run05):
    _, r = run05
    sf = r.summary["scale_fit"]
    # calibrated area vs true area of isolated single bubbles (-0.6 % here); the edge offset
    # of the segmenter is found (the rim inflates small bubbles): ~1.3 px
    assert abs(sf["truth_median_error_pct"]) < 5.0
    assert sf["scatter_pct"] < 12.0
    assert 0.3 < sf["edge_px"] < 2.5
    assert r.summary["position_fit"]["truth_rms_x_c"] < 0.005     # < 1 mm of chord
    assert r.summary["pairing"]["n_pairs"] >= 50


def test_features_close_to_truth(run05):
    _, r = run05
    fe = r.summary["feature_error"]
    # median |error| over the single bubbles, against the true visible lives: all < 8 % here
    assert fe["max_area_mm2"] < 8.0 and fe["lifetime_s"] < 8.0 and fe["speed_m_s"] < 3.0
    assert r.summary["feature_error_median_pct"] < 10.0
    assert r.summary["rebound_agreement"] >= 0.75


def test_isolated_bubbles_use_the_footprint_ellipses():
    # two bubbles 9 px apart along y: circles of r = 3 px would not touch, but their
    # footprints are stretched spanwise (semi-axis 4.5 px along y) and do
    t = pd.DataFrame({"frame": [0, 0, 0], "bubble_id": [1, 2, 3], "visible": True,
                      "x_px": [50.0, 50.0, 120.0], "y_px": [50.0, 59.0, 50.0],
                      "area_px": [np.pi * 9] * 3,
                      "ax_px": [2.0] * 3, "ay_px": [0.0] * 3, "bx_px": [0.0] * 3,
                      "by_px": [4.5] * 3})
    assert list(score.isolated_bubbles(t, margin_px=1.0)) == [3]
    circles = t.drop(columns=["ax_px", "ay_px", "bx_px", "by_px"])
    assert list(score.isolated_bubbles(circles, margin_px=1.0)) == [1, 2, 3]


def test_bad_inputs(tmp_path, run05):
    ctx0, r = run05
    p = load("params/ci.yaml")
    ctx = context(p, str(tmp_path))
    with pytest.raises(ChainError, match="notebook 04"):
        stage.read_cavities(ctx)
    with pytest.raises(InputError, match="too few"):
        fit_scale(r.pairs.head(3))
    files = load("params/ci.yaml", source="files")
    with pytest.raises(ParamsError, match="bubbles.video"):
        stage.fast_source(context(files, str(tmp_path)))
    # stereo frames that never coincide with a fast frame
    cav = pd.read_parquet(ctx0.data / "cavities.parquet")
    with pytest.raises(InputError, match="stereo_every"):
        pair_with_stereo(r.detections[r.detections["frame"] % 10 == 0], cav,
                         stereo_every=p.bubbles.stereo_every, stereo_offset=3)


def test_single_bubble_positions_for_the_paper_table():
    # two bubbles convected at 0.01 x/c per frame, growing to a maximum at frame 8, collapsing
    # at frame 16, rebounding to frame 19 and gone at frame 22 (symmetric peaks: the refined
    # key events fall on the samples); the second starts 0.1 x/c further downstream
    from cavilib.plots import single_bubble_positions
    k = np.arange(23)
    area = np.r_[110 - 13 * (8 - k[:9]), 110 - 13 * (k[9:17] - 8), 6 + 13 * (k[17:20] - 16),
                 45 - 13 * (k[20:] - 19)].astype(float)
    rows = [pd.DataFrame({"bubble": b, "t_s": 1e-4 * k, "x_c": 0.02 + 0.1 * b + 0.01 * k,
                          "area_mm2": area, "interpolated": False}) for b in (0, 1)]
    tracks = pd.concat(rows, ignore_index=True)
    feats = pd.DataFrame(index=pd.Index([0, 1], name="bubble"))
    v = single_bubble_positions(tracks, feats, smooth=1, rebound_prominence=0.08)
    assert v["A.inception_x_c"] == pytest.approx(0.07)
    assert v["A.max_x_c"] == pytest.approx(0.15)
    assert v["A.collapse_x_c"] == pytest.approx(0.23)
    assert v["A.extent_end_x_c"] == pytest.approx(0.24 + 0.95 * 0.1)
    assert single_bubble_positions(tracks.drop(columns="x_c"), feats) == {}


def test_summary_writes_the_twin_scores_last_and_reads_by_key(run05):
    _, r = run05
    d = r.summary.to_dict()
    keys = list(d)
    assert keys.index("segment") < keys.index("tracking") == keys.index("segment") + 1
    assert "tracking" in r.summary and r.summary["n_single_bubbles"] == r.summary.n_single_bubbles
    assert r.summary.twin.tracking == d["tracking"]
    # the paper table of notebook 05 has every §4.2 row, and says ci is a tiny twin
    from cavilib.plots import PAPER_KEYS_05, bubbles_paper_table
    t = bubbles_paper_table(r)
    assert list(t.index) == list(PAPER_KEYS_05) and "tiny twin" in t.attrs["note"]
    assert t.loc["bubbles.n_single", "this run"] == r.summary.n_single_bubbles
