"""The R-P panel's text agrees with the model it draws (built without a front end)."""
import matplotlib
import numpy as np
import pandas as pd

from cavilib import plots

matplotlib.use("Agg")
X = np.linspace(0.05, 0.6, 30)
TRACKS = pd.DataFrame({"bubble": 0, "x_c": X, "area_mm2": np.sin(np.pi * (X - 0.05) / 0.55) ** 2})
MEDIAN = pd.DataFrame({"x": X, "median": TRACKS["area_mm2"], "q25": 0.0, "q75": 1.0})


def _model(cavitates):
    def fn(R0, mode):
        return {"curve": pd.DataFrame({"x_c": X, "area_mm2": R0 * TRACKS["area_mm2"]}),
                "x_max": 0.3, "x_collapse": 0.45, "R0_m": R0 * 1e-3, "sigma": 0.64,
                "area_max_mm2": R0, "x_rebounds": [0.5, 0.55, 0.58], "rebound_ratios": [1.0] * 3,
                "cavitates": cavitates}
    return fn


def _info(box):
    return box.children[1].value


def test_non_cavitating_model_reports_no_collapse_nor_rebounds():
    text = _info(plots.rp_widget(TRACKS, MEDIAN, _model(False), R0_mm=0.3))
    assert "does not cavitate" in text and "no collapse, no rebounds" in text
    assert "3 rebounds" not in text


def test_cavitating_model_reports_its_rebounds():
    text = _info(plots.rp_widget(TRACKS, MEDIAN, _model(True), R0_mm=0.3))
    assert "model cavitates" in text and "first collapse at 0.450" in text and "3 rebounds" in text


def test_track_browser_rings_the_tracked_blob_in_its_crop():
    import types

    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle
    yy, xx = np.mgrid[:120, :120]
    # two dark blobs; the tracked one is at (50.3, 60.7) with radius 5 px, the other 12 px away
    img = np.full((120, 120), 200, np.uint8)
    img[(xx - 50.3) ** 2 + (yy - 60.7) ** 2 <= 25] = 20
    img[(xx - 62.0) ** 2 + (yy - 60.0) ** 2 <= 9] = 20
    tracks = pd.DataFrame({"bubble": 7, "frame": [0, 1], "interpolated": False, "x_px": 50.3,
                           "y_px": 60.7, "t_s": [0.0, 1e-4], "area_mm2": 1.0, "area_px": np.pi * 25})
    result = types.SimpleNamespace(tracks=tracks, features=pd.DataFrame(index=[7]), source=[img, img])
    plt.close("all")
    plots.track_browser(result)
    ax = plt.gcf().axes[0]
    ring = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(ring) == 1 and "bubble 7" in ax.get_title()
    (cx, cy), r = ring[0].center, ring[0].radius
    crop = np.asarray(ax.images[0].get_array())
    assert crop[int(round(cy)), int(round(cx))] == 20          # the ring's centre is on the blob
    assert 5 <= r <= 8 < 11.7                                  # ... enclosing only that blob
