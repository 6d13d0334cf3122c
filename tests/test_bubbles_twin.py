"""The bubble twin: Keller–Miksis wall bubbles on the foil, footprints, rendering, per-condition density."""
import numpy as np
import pandas as pd
import pytest

from cavilib import stats
from cavilib.foil import surface_grid
from cavilib.params import load
from cavilib.synth import bubbles as B
from cavilib.synth.campaign import twin_rig

CI = "params/ci.yaml"


def _params(**kw):
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    base = dict(twin__bubbles__n_frames=30)
    base.update(kw)
    return load(root / CI, **base)


@pytest.fixture(scope="module")
def world_a():
    return B.bubble_world(_params())


def _truth_ratio(world, params, n_frames, step_mm=0.8):
    g = surface_grid(world.pose, x_range_c=(0.0, 0.85), y_range_mm=params.foil.surface.y_range_mm,
                     dx_mm=step_mm, dy_mm=step_mm)
    s, y = B.surface_sy(g["points_mm"], world.pose)
    occ = stats.occupancy_init(g["area_mm2"])
    for k in range(n_frames):
        occ = stats.occupancy_update(occ, B.footprint_index_sy(world, k / params.stereo_fps, s, y) >= 0)
    return stats.ica_tca(occ)


def test_world_tables_have_the_contract_columns(world_a):
    assert list(world_a.bubbles.columns[:9]) == ["bubble_id", "kind", "t_release_s", "x0_c", "y_mm",
                                                "R0_mm", "sigma", "speed_factor", "z_off_mm"]
    for c in B.PATH_COLUMNS:
        assert c in world_a.path.columns
    kinds = set(world_a.bubbles["kind"])
    assert {"single", "free"} <= kinds and "agglomerate" not in kinds      # A has no sheet
    single = world_a.bubbles[world_a.bubbles.kind == "single"]
    assert single["x0_c"].between(0.035, 0.07).all()        # the paper's onset band, 3-7 %
    assert (world_a.bubbles.loc[world_a.bubbles.kind == "free", "z_off_mm"] > 0).all()
    assert np.isclose(world_a.duration_s, 30 / 1100.0)
    # the path grid is the fast camera's frame period
    p = world_a.path[world_a.path.bubble_id == single.bubble_id.iloc[0]]
    assert np.allclose(np.diff(p["t_s"]), B.PATH_DT_S)


def test_condition_a_looks_like_the_paper(world_a):
    """Onset, maximum near 25-32 % of chord, collapse and one rebound, 10-30 mm2 bubbles."""
    path = world_a.path.merge(world_a.bubbles[["bubble_id", "kind"]], on="bubble_id")
    wall = path[(path.kind == "single") & (path.area_mm2 > 0.5)]
    bins = np.linspace(0, 0.7, 36)
    d = stats.chordwise_distribution(wall, bins=bins, min_count=20)
    x_peak = d.loc[d["median"].idxmax(), "x_c_mid"]
    assert 0.25 <= x_peak <= 0.32
    assert 10.0 <= d["median"].max() <= 35.0
    # rebounds damped after the first: nothing beyond ~0.6, and hardly anything beyond 0.5;
    # the onset in the paper's band, 3-7 % of the chord
    assert wall["x_c"].max() < 0.63
    assert (wall["x_c"] > 0.5).mean() < 0.05
    assert 0.03 <= wall["x_c"].min() <= 0.07


def test_truth_area_ratio_and_density_order():
    ratios = {}
    for name, ratio in (("A", 0.97), ("B", 0.93), ("C", 0.89)):
        p = _params(condition__sigma_ratio=ratio, twin__bubbles__n_frames=16)
        ratios[name] = _truth_ratio(B.bubble_world(p), p, 16)
    assert abs(ratios["A"] - 0.10) < 0.05
    assert ratios["C"] > ratios["B"] > ratios["A"]
    assert ratios["C"] > 0.6


def test_sheet_of_condition_c_spans_22_to_70_percent():
    p = _params(condition__sigma_ratio=0.89, twin__bubbles__n_frames=10)
    w = B.bubble_world(p)
    assert (w.bubbles.kind == "agglomerate").sum() == 1
    up, dn = B._sheet_edges(w.sheet, np.linspace(-40, 40, 200), 0.004)
    assert abs(np.median(B.x_c_of_arc(up)) - 0.22) < 0.03
    assert abs(np.median(B.x_c_of_arc(dn)) - 0.70) < 0.03
    assert np.std(up) > 0.3                       # jagged


def test_footprint_area_is_the_model_area(world_a):
    st = B.states_at(world_a, 0.01)
    row = st[st.kind == "single"].sort_values("area_mm2").iloc[-1]
    s_c = float(B.arc_length_mm(row.x_c))
    r = 1.3 * max(row.a_mm, row.b_mm)
    S, Y = np.meshgrid(np.arange(s_c - r, s_c + r, 0.02), np.arange(row.y_mm - r, row.y_mm + r, 0.02))
    q, _, _ = B._inside_q(S, Y, row.to_dict(), world_a._arrays["shape"][row.bubble_id])
    area = (q < 1).sum() * 0.02 ** 2
    assert area == pytest.approx(row.area_mm2, rel=0.01)
    assert row.R_mm == pytest.approx(np.sqrt(row.area_mm2 / np.pi), rel=1e-3)  # both interpolated


def test_render_is_deterministic_and_labels_match_states():
    p = _params(twin__image_size=[320, 200], twin__refraction=False, twin__bubbles__n_frames=4)
    w = B.bubble_world(p)
    v1, v2 = B.stereo_video(p, w)
    a, ta = v1.render(2)
    b, tb = v1.render(2)
    assert a.dtype == np.uint8 and a.shape == (200, 320)
    assert np.array_equal(a, b) and np.array_equal(ta, tb)
    assert not np.array_equal(a, v1[3])
    st = B.states_at(w, v1.time_s(2))
    ids = set(np.unique(ta[ta > 0]) - 1)
    assert ids <= set(st.loc[st.kind == "single", "bubble_id"])
    free_ids = set(-np.unique(ta[ta < 0]) - 1)
    assert free_ids <= set(st.loc[st.kind == "free", "bubble_id"])
    # front-lit: rims brighter than the foil, so the footprints are brighter on average
    assert a[ta > 0].mean() > a[ta == 0].mean()
    # the fast camera sees the same world
    f = B.fast_video(p, w)
    img, lab = f.render(20)
    assert img.shape == (p.twin.fast_image_size[1], p.twin.fast_image_size[0])
    assert f.time_s(20) == pytest.approx(v1.time_s(2))


def test_true_cavities_group_overlapping_bubbles(world_a):
    groups, b2c = B.true_cavities(world_a, 0.012)
    assert len(groups) > 5
    single = groups[groups.n_bubbles == 1]
    st = B.states_at(world_a, 0.012).set_index("bubble_id")
    for b, c in list(b2c.items())[:20]:
        if groups.loc[c, "n_bubbles"] == 1:
            assert groups.loc[c, "area_mm2"] == pytest.approx(st.loc[b, "area_mm2"])
    assert (groups.loc[groups.n_bubbles > 1, "kind"] == "agglomerate").all()
    assert len(single) >= 1


def test_world_part_is_cached_on_disk(tmp_path):
    p = _params(twin__bubbles__n_frames=3, seed=123)
    out = B.ensure_bubbles(p, tmp_path)
    assert out["bubbles"].is_file() and out["path"].is_file()
    B._WORLD_CACHE.clear()
    w = B.bubble_world(p, twin_dir=tmp_path)
    b = pd.read_parquet(out["bubbles"])
    assert len(w.bubbles) == len(b)
