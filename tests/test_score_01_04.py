"""synth/score.py sections 01-04 on hand-made measurements with known errors."""
import numpy as np
import pandas as pd
import pytest

from cavilib.synth import score


def test_segmentation_iou_closed_form():
    a = np.zeros((4, 4), int)
    b = np.zeros((4, 4), int)
    a[0, :3] = 1                 # 3 px
    b[0, 1:] = 2                 # 3 px, 2 shared
    assert score.segmentation_iou(a, b) == pytest.approx(2 / 4)
    assert score.segmentation_iou(np.zeros((2, 2), int), np.zeros((2, 2), int)) == 1.0


def test_label_dots_and_mismatch_rate():
    truth = pd.DataFrame({"frame": [0, 0, 1], "dot_id": [7, 8, 7], "kind": ["dot", "dot", "dot"],
                          "x1_px": [10.0, 50.0, 10.0], "y1_px": [10.0, 10.0, 10.0],
                          "visible_cam1": [True, True, True]})
    det = pd.DataFrame({"frame": [0, 0, 1, 1], "x_px": [11.0, 50.5, 10.0, 40.0],
                        "y_px": [10.0, 12.0, 13.5, 10.0]})
    out = score.label_dots(det, truth, camera=0)
    # within DOT_MATCH_PX of a true spot of the SAME frame, else -1 / "none"
    assert out["truth_id"].tolist() == [7, 8, -1, -1]
    assert out["truth_kind"].tolist() == ["dot", "dot", "none", "none"]
    m = pd.DataFrame({"i1": [0, 1], "i2": [0, 0]})
    assert score.dot_mismatch_rate(m, out, out) == pytest.approx(0.5)


def test_cavity_truth_summary_area_errors():
    cav = pd.DataFrame({"area_mm2": [10.5, 4.0, 2.2, 9.0], "true_area_mm2": [10.0, 4.0, 2.0, np.nan],
                        "matched": [True, True, True, False], "true_complete": [True] * 4,
                        "true_kind": ["single", "single", "agglomerate", ""],
                        "kind": ["cavity"] * 4, "touches_border": [False] * 4,
                        "area1_px": [400, 160, 30, 300], "area2_px": [390, 170, 40, 300]})
    single = pd.Series([True, True, True, True])
    out = score.cavity_truth_summary(cav, [0.8, 0.9, 0.7], None, single=single,
                                     min_area_mm2=1.0, x_c=np.zeros(3), bins=np.linspace(0, 1, 3))
    ae = out["area_error"]
    assert ae["n"] == 3 and ae["median_abs_pct"] == pytest.approx(5.0)     # +5, 0, +10 %
    assert ae["n_single"] == 2 and ae["median_abs_pct_merged"] == pytest.approx(10.0)
    assert ae["n_resolved"] == 2 and ae["bias_pct_resolved"] == pytest.approx(2.5)
    assert out["segmentation_iou"] == pytest.approx(0.8)
    assert out["matched_fraction"] == pytest.approx(0.75) and out["n_unmatched_cavities"] == 1
    assert "ica_tca_true" not in out
