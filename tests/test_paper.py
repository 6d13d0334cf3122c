"""cavilib.paper: the paper's numbers and the comparison table."""
import numpy as np
import pytest

from cavilib import paper
from cavilib.errors import CavilibError


def test_paper_table_ranges_contain_values():
    p = paper.PAPER
    assert (p["low"] <= p["value"]).all() and (p["value"] <= p["high"]).all()
    # the stated ranges are the paper's own
    assert tuple(p.loc["A.inception_x_c", ["low", "high"]]) == (0.03, 0.07)
    assert tuple(p.loc["A.max_x_c", ["low", "high"]]) == (0.27, 0.31)
    assert p.loc["table3.resolution_mm2", "value"] == 0.036
    assert len(paper.TABLE3_KEYS) == 13


def test_compare_to_paper_difference_and_within():
    t = paper.compare_to_paper({"A.ica_tca": 0.30, "C.ica_tca": 0.96, "bubbles.n_single": 12,
                                "A.max_x_c": None})
    assert list(t.index) == ["A.ica_tca", "C.ica_tca", "bubbles.n_single", "A.max_x_c"]
    assert t.loc["A.ica_tca", "difference"] == pytest.approx(0.20)
    assert t.loc["A.ica_tca", "within"] is False
    assert bool(t.loc["C.ica_tca", "within"])
    assert not bool(t.loc["bubbles.n_single", "within"])
    assert t.loc["A.max_x_c", "within"] is None and np.isnan(t.loc["A.max_x_c", "this run"])


def test_compare_to_paper_unknown_key():
    with pytest.raises(CavilibError, match="unknown key"):
        paper.compare_to_paper({"A.nonsense": 1.0})


def test_table3_from_summaries_one_resolution_definition():
    s01 = {"selected_model": 3, "square_mm": 5.0,
           "models": {"3": {"heldout": {"mean_abs_mm": 0.02, "max_mm": 0.5, "max_pct": 10.0}}}}
    r = {"mean_mm": 0.01, "max_mm": 0.05, "mean_pct": 0.2, "max_pct": 1.0}
    s02 = {"reprojection": {"with_dewarp": r, "without_dewarp": dict(r, mean_mm=0.03)}}
    s04 = {"resolution_element_mm2": {"cam1": 0.030, "cam2": 0.045}}
    t = paper.table3(s01, s02, s04)
    assert list(t.index) == paper.TABLE3_KEYS
    assert t.loc["table3.calibration_mean_pct", "this run"] == pytest.approx(0.4)
    assert t.loc["table3.resolution_mm2", "this run"] == pytest.approx(0.045)  # the coarser camera
    assert not bool(t.loc["table3.calibration_max_mm", "within"])  # 0.5 mm > 2 x 0.095 mm
    assert bool(t.loc["table3.with_dewarp_mean_mm", "within"])


def test_cavities_values_reads_summary():
    s = {"condition": "ci_C", "ica_tca_mean": 0.8, "extent_x_c": [0.02, 0.7],
         "collapse_region": [0.6, 0.7], "chordwise": [],
         "occupancy_profile": {"x_c_mid": [0.05, 0.15, 0.25, 0.35],
                               "occupancy": [0.01, 0.1, 0.5, 0.9]}}
    v = paper.cavities_values(s)
    assert v["C.collapse_x_c"] == pytest.approx(0.65)
    assert v["C.extent_end_x_c"] == 0.7
    assert v["C.agglomerate_start_x_c"] == pytest.approx(0.25)
    assert paper.condition_letter("ci") == "A" and paper.condition_letter("ci_B") == "B"


def test_resolution_element_is_area_per_pixel_whatever_the_grid():
    from cavilib.silhouette import resolution_element_mm2
    # a plane imaged at 0.2 mm per pixel (0.04 mm² per pixel), sampled by grids coarser and
    # finer than the pixels
    for d in (0.05, 0.4, 1.0):
        x, y = np.meshgrid(np.arange(0, 20, d), np.arange(0, 10, d))
        px = np.column_stack([x.ravel() / 0.2, y.ravel() / 0.2])
        area = np.full(x.size, d * d)
        r = resolution_element_mm2(px, x.shape, area, np.ones(x.size, bool))
        assert r == pytest.approx(0.04, rel=1e-9)


def test_outside_reasons_computed_from_the_profiles():
    x = [0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65]
    sA = {"condition": "ci", "n_frames": 60, "extent_x_c": [0.02, 0.56],
          "occupancy_profile": {"x_c_mid": x, "occupancy": [0.02, 0.1, 0.2, 0.1, 0.005, 0.001, 0.0]}}
    # C: upstream bins cover 0.1 and 0.3; the agglomerate from 0.25 covers 1.0, 0.9, ...
    sC = {"condition": "ci_C", "n_frames": 60, "extent_x_c": [0.02, 0.7],
          "occupancy_profile": {"x_c_mid": x, "occupancy": [0.1, 0.3, 1.0, 1.0, 1.0, 0.9, 0.05]}}
    cmp = paper.compare_to_paper({"A.extent_end_x_c": 0.56, "C.ica_tca": 0.62, "A.ica_tca": 0.1})
    why = paper.outside_reasons(cmp, {"A": sA, "C": sC})
    assert list(why.index) == ["A.extent_end_x_c", "C.ica_tca"]       # A.ica_tca is within
    a = why.loc["A.extent_end_x_c", "reason"]
    assert "60 frames" in a and "at most 0.1 %" in a and "below 5 % of its peak" in a
    assert "x/c 0.45" in a                      # 0.005 < 5 % of 0.2 first at 0.45
    c = why.loc["C.ica_tca", "reason"]
    # bound: (0.1 + 0.3 + 5 bins at 1) / 7 = 0.7714
    assert "<= 0.77" in c and "x/c < 0.25" in c and "20 %" in c
    with pytest.raises(CavilibError, match="within"):
        paper.outside_reasons(cmp.drop(columns="within"), {})


def test_outside_reasons_names_the_first_bin_of_an_early_onset():
    s = {"condition": "ci", "extent_x_c": [0.02, 0.45],
         "chordwise": [{"x_c_lo": 0.0, "x_c_hi": 0.02, "n": 0, "median": None},
                       {"x_c_lo": 0.02, "x_c_hi": 0.04, "n": 51, "median": 1.42}]}
    cmp = paper.compare_to_paper({"A.inception_x_c": 0.02, "B.ica_tca": 0.1})
    why = paper.outside_reasons(cmp, {"A": s})
    assert "[0.02, 0.04]" in why.loc["A.inception_x_c", "reason"]
    assert "51 single cavities, median 1.4 mm²" in why.loc["A.inception_x_c", "reason"]
    assert why.loc["B.ica_tca", "reason"] == "no computed explanation"   # no B summary given


def test_outside_reasons_calls_a_flat_top_a_plateau():
    s = {"condition": "ci", "chordwise": [
        {"x_c_lo": 0.20, "x_c_hi": 0.22, "n": 80, "median": 18.0},
        {"x_c_lo": 0.22, "x_c_hi": 0.24, "n": 80, "median": 26.9},
        {"x_c_lo": 0.24, "x_c_hi": 0.26, "n": 80, "median": 24.6},
        {"x_c_lo": 0.28, "x_c_hi": 0.30, "n": 80, "median": 26.4},
        {"x_c_lo": 0.30, "x_c_hi": 0.32, "n": 80, "median": 19.9}]}
    v = paper.cavities_values(s)
    # the running mean over 3 bins: (26.9 + 24.6 + 26.4) / 3 at 0.25 beats the bin peak at 0.23
    assert v["A.max_x_c"] == pytest.approx(0.25)
    why = paper.outside_reasons(paper.compare_to_paper(v, ["A.max_x_c"]), {"A": s})
    assert "from x/c 0.23 to 0.29" in why.loc["A.max_x_c", "reason"]


def test_outside_reasons_name_a_short_tail_and_the_twins_truth():
    x = [0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65]
    sB = {"condition": "ci_B", "n_frames": 60, "extent_x_c": [0.03, 0.53],
          "occupancy_profile": {"x_c_mid": x, "occupancy": [0.05, 0.2, 0.3, 0.2, 0.01, 0.0, 0.0]},
          "twin_truth": {"extent_x_c_true": [0.033, 0.527], "ica_tca_true": 0.24}}
    cmp = paper.compare_to_paper({"B.extent_end_x_c": 0.53, "B.ica_tca": 0.1})
    why = paper.outside_reasons(cmp, {"B": sB})
    b = why.loc["B.extent_end_x_c", "reason"]
    # below the range: the paper's tail (B's collapse-born vortices) is named, with the run's end
    assert "horse-shoe vortices" in b and "no cavitation beyond x/c 0.530" in b
    assert "the twin's truth, by the same rule: extent x/c 0.033-0.527" in b
    assert "0.240" in why.loc["B.ica_tca", "reason"]          # no profile reason: the truth


def test_maximum_read_off_the_smoothed_median_curve():
    # a smooth peak at x/c 0.29 (a bin centre) with 10 % scatter of each bin's median, as a
    # median of ~100 cavities has: the smoothed curve finds the peak more closely than the bin
    rng = np.random.default_rng(3)
    mid = np.arange(0.01, 0.6, 0.02)
    true = 25 * np.exp(-((mid - 0.29) / 0.1) ** 2) + 1.0
    err_s, err_raw = [], []
    for _ in range(200):
        noisy = true * (1 + 0.10 * rng.standard_normal(mid.size))
        rows = [{"x_c_lo": m - 0.01, "x_c_hi": m + 0.01, "x_c_mid": m, "n": 90, "median": v}
                for m, v in zip(mid, noisy)]
        rows[-1]["median"] = None                  # an empty bin stays empty
        err_s.append(abs(paper.cavities_values({"condition": "ci", "chordwise": rows})
                         ["A.max_x_c"] - 0.29))
        err_raw.append(abs(mid[np.argmax(noisy)] - 0.29))
    err_s, err_raw = np.array(err_s), np.array(err_raw)
    assert np.mean(err_s) < 0.7 * np.mean(err_raw)
    assert np.mean(err_s <= 0.021) > 0.9          # within one bin of the truth in > 90 % of draws
