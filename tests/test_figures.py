"""The figure check: every figure of the plots functions, drawn on small synthetic inputs, has
labelled axes with units and no text overlapping the axes' labels; outliers do not set the axes;
the run index maps every figure file to the paper's figure or table (Figs. 4-16, Tables 2-4)."""
import json
import re
from pathlib import Path
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from cavilib import features as feat  # noqa: E402
from cavilib import plots, report  # noqa: E402
from cavilib.figcheck import (LEGEND_MAX_SHARE, check_figure, figure_problems,  # noqa: E402
                              legend_covers_data, legend_problems, placeholder_panels)

ROOT = Path(__file__).resolve().parent.parent


def _fig(ax_or_axes):
    a = ax_or_axes
    if isinstance(a, (list, tuple)):
        a = a[0]
    if hasattr(a, "flat"):
        a = a.flat[0]
    return a.figure


# ------------------------------------------------------------------ synthetic inputs
@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(7)


def _residuals(rng):
    rows = []
    x, y = np.meshgrid(np.linspace(40, 600, 9), np.linspace(40, 360, 6))
    x, y = x.ravel(), y.ravel()
    for cam in ("cam1", "cam2"):
        sx, sy = 0.04 * (x - 320) / 320, 0.04 * (y - 200) / 200   # a small radial field
        nx, ny = rng.normal(0, 0.1, (2, x.size))
        ax_, ay_ = nx + rng.normal(0, 0.005, x.size), ny   # H takes out the field, not the noise
        for est in ("ransac", "lstsq"):
            rows.append(pd.DataFrame({
                "camera": cam, "set": "test", "estimator": est, "pair": 0, "x_px": x, "y_px": y,
                "dx_before_px": sx + nx, "dy_before_px": sy + ny, "dx_after_px": ax_,
                "dy_after_px": ay_, "before_px": np.hypot(sx + nx, sy + ny),
                "after_px": np.hypot(ax_, ay_), "inlier": True}))
    return pd.concat(rows, ignore_index=True)


def _dist(rng, n_bins=20, peak=0.3):
    e = np.linspace(0, 1, n_bins + 1)
    mid = 0.5 * (e[1:] + e[:-1])
    med = np.where(mid < 0.5, 8 * np.exp(-((mid - peak) / 0.1) ** 2) + 0.5, np.nan)
    return pd.DataFrame({"x_c_lo": e[:-1], "x_c_hi": e[1:], "x_c_mid": mid,
                         "n": np.where(np.isfinite(med), 10, 0), "median": med,
                         "q25": 0.6 * med, "q75": 1.5 * med})


def _features(rng, n=60):
    amax = rng.gamma(4, 5, n)
    f = pd.DataFrame({"max_area_mm2": amax,
                      "max_rebound_area_mm2": np.where(rng.random(n) < 0.6, 0.3 * amax, 0.0),
                      "growth_time_s": rng.normal(2e-3, 3e-4, n),
                      "collapse_time_s": rng.normal(5e-4, 1e-4, n),
                      "rebound_time_s": rng.normal(3e-4, 1e-4, n).clip(0),
                      "lifetime_s": rng.normal(4e-3, 5e-4, n),
                      "growth_slope_mm2_s": amax / 2e-3,
                      "speed_m_s": rng.normal(8.5, 0.5, n)})
    f.loc[0, "max_area_mm2"] = 60 * f["max_area_mm2"].median()   # one huge outlier
    f.index.name = "bubble"
    return f


def _tracks(rng, n=30, artefact=True):
    rows = []
    for b in range(n):
        xc = np.linspace(0.05, 0.4, 15)
        a = 20 * np.sin(np.pi * np.linspace(0, 1, 15)) * rng.uniform(0.5, 1.5) + 0.5
        rows.append(pd.DataFrame({"bubble": b, "x_c": xc, "area_mm2": a, "kind": "single",
                                  "interpolated": False, "frame": np.arange(15) + b,
                                  "x_px": 20 + 10 * np.arange(15), "y_px": 10 + 6 * b,
                                  "area_px": 10 * a, "t_s": (np.arange(15) + b) / 1e4}))
    if artefact:
        rows.append(pd.DataFrame({"bubble": n, "x_c": [0.0, 0.01], "area_mm2": [550.0, 540.0],
                                  "kind": "border", "interpolated": False, "frame": [0, 1],
                                  "x_px": [1, 1], "y_px": [100, 100], "area_px": [5500, 5400],
                                  "t_s": [0, 1e-4]}))
    return pd.concat(rows, ignore_index=True)


def _figures(rng):
    """(name, figure) of every figure function of the figures' own modules."""
    out = []
    res = _residuals(rng)
    out.append(("dewarp_quiver", _fig(plots.dewarp_quiver(res, image_size=(640, 400)))))
    out.append(("dewarp_histograms", _fig(plots.dewarp_histograms(res))))
    t3 = pd.DataFrame({"this run [mm]": [0.01, 0.05, 0.012, 0.06], "paper [mm]": [0.016, 0.098,
                                                                                  0.021, 0.106]},
                      index=[f"{s} total reprojection error ({w})" for w in
                             ("with dewarping", "without dewarping") for s in ("mean", "max")])
    out.append(("table3_bars", _fig(plots.table3_bars(t3))))
    cmp = pd.DataFrame({"condition": ["ci", "ci_B", "ci_C"], "sigma_ratio": [0.97, 0.93, 0.89],
                        "available": [True, True, False], "delta_p_pa": [9e4, 9.2e4, None],
                        "before_mean_px": [0.12, 0.13, np.nan],
                        "after_mean_px": [0.1, 0.1, np.nan],
                        "without_mean_mm": [0.02, 0.021, np.nan],
                        "with_mean_mm": [0.019, 0.019, np.nan]})
    out.append(("vacuum_effect", _fig(plots.vacuum_effect(cmp))))
    img = rng.uniform(0, 255, (80, 120))
    lab = np.zeros((80, 120), int)
    lab[10:20, 10:20], lab[40:55, 60:80] = 1, 2
    out.append(("segmentation_pair", _fig(plots.segmentation_pair([img, img], [lab, lab],
                                                                  [lab, lab]))))
    out.append(("matching_pair", _fig(plots.matching_pair([img, img], [lab, lab], [[1, 1]]))))
    xs, ys = np.meshgrid(np.linspace(0, 100, 40), np.linspace(-30, 30, 25))
    P = np.column_stack([xs.ravel(), ys.ravel(), 5 * np.sin(np.pi * xs.ravel() / 200)])
    pc = np.full(P.shape[0], -1)
    pc[(np.abs(P[:, 0] - 30) < 5) & (np.abs(P[:, 1]) < 5)] = 0
    out.append(("surface_cavities", _fig(plots.surface_cavities(
        P @ np.array([[0.9, 0.1, 0.4], [-0.1, 1.0, 0.0], [-0.4, 0.0, 0.9]]) + [0, 0, 350],
        (25, 40), pc, x_c=P[:, 0] / 200, n_matched=2))))
    d = _dist(rng)
    out.append(("chordwise_distribution", _fig(plots.chordwise_distribution(
        d, marks={"max": 0.3, "collapse start": 0.35}, with_all=_dist(rng, peak=0.32)))))
    out.append(("frame_and_distribution", _fig(plots.frame_and_distribution(
        img, lab, d, marks={"max": 0.3}, title="condition ci"))))
    runs = {"ci": {"single": d, "all": d, "figure": "Fig. 9"},
            "ci_C": {"single": _dist(rng, peak=0.2), "all": None, "figure": "Fig. 11"}}
    out.append(("condition_distributions", _fig(plots.condition_distributions(
        runs, paper_marks={"ci": {"max": 0.29, "collapse": 0.35}}))))
    gt = pd.DataFrame({"sigma_ratio": [0.97, 0.89], "sigma_v": [0.64, 0.587],
                       "extent_start": [0.02, 0.02], "extent_end": [0.5, 0.7],
                       "ica_tca": [0.2, 0.76], "collapse_start": [0.3, 0.6],
                       "collapse_end": [0.35, 0.7]}, index=pd.Index(["ci", "ci_C"]))
    from cavilib.stages.cavities import PAPER_GLOBAL
    out.append(("global_characteristics", _fig(plots.global_characteristics(
        gt, paper=PAPER_GLOBAL))))
    f = _features(rng)
    out.append(("feature_distributions", _fig(plots.feature_distributions(f, truth=f * 1.02))))
    tidy = feat.correlations(f, seed=1)
    out.append(("correlation_figure", _fig(plots.correlation_figure(f, tidy))))
    out.append(("track_overview", _fig(plots.track_overview(_tracks(rng)))))
    t = np.linspace(0, 4e-3, 40)
    area = np.where(t < 2.5e-3, 20 * np.sin(np.pi * t / 5e-3), 0) \
        + np.where((t > 2.8e-3) & (t < 3.6e-3), 5 * np.sin(np.pi * (t - 2.8e-3) / 8e-4), 0) + 0.2
    ev = feat.key_events(t, area)
    life = pd.DataFrame({"t_s": t, "area_mm2": area})
    speed = pd.DataFrame({"t_s": t, "speed_m_s": 8 + rng.normal(0, 0.3, t.size),
                          "reliable": t < 2e-3})
    out.append(("key_events_figure", _fig(plots.key_events_figure(life, speed, ev,
                                                                  truth_life=life))))
    crops = [{"label": f"({c}) x", "t_ms": 0.1 * k, "area_mm2": 3.0,
              "image": rng.uniform(0, 255, (24, 24))} for k, c in enumerate("abcdef")]
    out.append(("lifecycle_strip", _fig(plots.lifecycle_strip(crops))))
    cloud = pd.DataFrame({"x_c": rng.uniform(0.05, 0.6, 300), "span_mm": rng.uniform(-30, 30, 300),
                          "height_mm": rng.normal(5, 0.1, 300),
                          "residual_mm": rng.normal(0, 0.05, 300),
                          "inlier": rng.random(300) > 0.05})
    out.append(("dot_cloud", _fig(plots.dot_cloud(cloud))))
    out.append(("surface_residuals", _fig(plots.surface_residuals(cloud))))
    grid = {"grid_shape": (25, 40), "points_mm": P, "area_mm2": np.full(len(P), 0.16)}
    out.append(("foil_surface", _fig(plots.foil_surface(grid, cloud=cloud))))
    return out


@pytest.fixture(scope="module")
def figures(rng):
    figs = _figures(rng)
    yield figs
    plt.close("all")


def test_every_figure_labelled_with_units_and_no_overlaps(figures):
    bad = {name: p for name, fig in figures if (p := figure_problems(fig))}
    assert not bad, bad


def test_no_legend_hides_titles_labels_or_data(figures):
    bad = {name: p for name, fig in figures if (p := legend_problems(fig))}
    assert not bad, bad


def _legend_axes(n=200):
    fig, ax = plt.subplots(figsize=(5, 3.5), layout="constrained")
    x = np.linspace(0.02, 0.98, n)
    ax.plot(x, 0.2 + 0.1 * np.sin(6 * x), "o", ms=2, label="data")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("x/c [-]")
    ax.set_ylabel("area [mm²]")
    ax.set_title("a title")
    return fig, ax, x


def test_legend_check_passes_a_clear_legend():
    fig, ax, _ = _legend_axes()
    ax.legend(loc="upper right")           # the data lie below y = 0.3: the corner is empty
    assert legend_problems(fig) == [] and legend_covers_data(fig) == 0
    assert check_figure(fig) == []
    plt.close("all")


def test_legend_check_flags_a_legend_over_the_title_and_labels():
    fig, ax, _ = _legend_axes()
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 0.97))     # up over the title
    p = legend_problems(fig)
    assert "legend of axes 0 overlaps the title of axes 0" in p, p
    fig2, ax2, _ = _legend_axes()
    ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.02))   # down over the x label
    p2 = legend_problems(fig2)
    assert "legend of axes 0 overlaps the x label of axes 0" in p2, p2
    assert "legend of axes 0 overlaps x tick labels of axes 0" in p2, p2
    fig3, ax3, _ = _legend_axes()
    fig3.legend(loc="outside left center")   # a figure legend beside the y label: clear
    assert legend_problems(fig3) == []
    fig4, ax4, _ = _legend_axes()
    fig4.legend(loc="center left", bbox_to_anchor=(0.0, 0.5))     # over the y label
    assert any(s.startswith("figure legend overlaps the y label") for s in legend_problems(fig4))
    plt.close("all")


def test_legend_check_counts_the_share_of_data_covered():
    fig, ax, x = _legend_axes()
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, 0.32))   # on the band of points
    fig.canvas.draw()
    lb = ax.get_legend().get_window_extent(fig.canvas.get_renderer())
    D = ax.transData.transform(np.column_stack([x, 0.2 + 0.1 * np.sin(6 * x)]))
    n = int(((D[:, 0] > lb.x0) & (D[:, 0] < lb.x1) & (D[:, 1] > lb.y0) & (D[:, 1] < lb.y1)).sum())
    assert n > LEGEND_MAX_SHARE * x.size      # the figure is made to fail
    assert legend_covers_data(fig) == n
    assert f"legend of axes 0 covers {n} of the {x.size} data points of axes 0 (more than 2 %)" \
        in legend_problems(fig)
    assert any("covers" in s for s in check_figure(fig))
    # one point of many under the legend is within the share; a larger max_share passes it too
    fig2, ax2, _ = _legend_axes()
    ax2.plot([0.93], [0.93], "s", label="one")
    ax2.legend(loc="upper right")
    assert legend_covers_data(fig2) == 1 and legend_problems(fig2) == []
    assert legend_problems(fig, max_share=1.0) == []
    plt.close("all")


def test_legend_check_sees_bars():
    fig, ax = plt.subplots(figsize=(4, 3), layout="constrained")
    ax.bar(np.arange(5), [1, 1, 1, 1, 9], label="counts")
    ax.set_xlabel("bin [-]")
    ax.set_ylabel("count [-]")
    ax.legend(loc="upper right")            # over the top of the tall bar
    assert legend_covers_data(fig) == 1
    assert any("covers 1 of the 5 data points" in s for s in legend_problems(fig))
    plt.close("all")


def test_the_check_catches_a_bad_figure():
    fig, (a, b) = plt.subplots(1, 2, figsize=(4, 2))
    a.plot([0, 1], [0, 1])
    a.set_xlabel("time")                  # no unit
    b.plot([0, 1], [0, 1])                 # no labels at all
    b.set_ylabel("y [mm]")
    b.set_xlabel("x [mm]")
    b.text(0.5, -0.12, "a note on the label", transform=b.transAxes, ha="center", va="top")
    p = figure_problems(fig)
    assert any("'time' has no [unit]" in s for s in p)
    assert any("y axis has numbers but no label" in s for s in p)
    assert any("overlaps" in s for s in p)
    fig2, ax2 = plt.subplots()
    ax2.plot(np.linspace(0, 1, 50), np.full(50, 0.98), "o", label="data")
    ax2.set_ylim(0, 1)
    ax2.legend(loc="upper left")
    assert legend_covers_data(fig2) > 0
    plt.close("all")


def test_outliers_shown_but_not_setting_the_axes(rng):
    plt.close("all")
    ax = plots.track_overview(_tracks(rng))
    assert ax.get_ylim()[1] < 100          # the 550 mm² artefact does not set the axis
    assert any("1 track beyond" in t.get_text() for t in ax.texts)
    f = _features(rng)
    axes = plots.feature_distributions(f)
    a0 = axes[0]                           # max extension, with one value 60x the median
    assert a0.get_xlim()[1] < f["max_area_mm2"].max() / 5
    assert any("1 bubble beyond" in t.get_text() for t in a0.texts)
    plt.close("all")


def test_correlation_figure_names_its_filter(rng):
    f = _features(rng)
    axes = plots.correlation_figure(f, feat.correlations(f, seed=1))
    titles = [a.get_title() for a in axes]
    assert any("no filter" in t for t in titles) and any("RANSAC" in t for t in titles)
    assert all("RANSAC filter" in t and "all" in t for t in titles[:3])
    # the cell numbers of both matrices are drawn at a readable size
    sizes = [t.get_fontsize() for a in axes[3:] for t in a.texts]
    assert sizes and min(sizes) >= 7
    plt.close("all")


def test_surface_cavities_in_foil_frame_and_counts():
    xs, ys = np.meshgrid(np.linspace(0, 100, 20), np.linspace(-30, 30, 10))
    body = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    c, s = np.cos(0.5), np.sin(0.5)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    world = body @ R.T + [10, 20, 360]
    B = plots.foil_frame_coords(world, body[:, 0] / 200, chord_mm=200)
    assert np.allclose(B[:, 0], body[:, 0])
    assert np.allclose(np.ptp(B[:, 2]), 0, atol=1e-9)          # flat plate: no height
    assert np.allclose(np.abs(B[:, 1] - np.median(B[:, 1])), np.abs(body[:, 1]), atol=1e-9)
    pc = np.full(len(world), -1)
    pc[:5] = 0
    ax = plots.surface_cavities(world, (10, 20), pc, x_c=body[:, 0] / 200, n_matched=3)
    assert ax.get_xlabel().startswith("chordwise") and "height" in ax.get_zlabel()
    assert "1 of the 3 matched cavities" in ax.figure._suptitle.get_text()
    plt.close("all")


def test_quiver_states_displacement_against_noise(rng):
    axes = plots.dewarp_quiver(_residuals(rng), image_size=(640, 400))
    notes = [a.get_title(loc="left") for a in axes.flat]
    assert any("fitted displacement" in n and "below the noise" in n
               and "measured vectors are noise" in n for n in notes)
    plt.close("all")


def test_no_placeholder_panels(rng):
    cmp = pd.DataFrame({"condition": ["ci", "ci_B"], "sigma_ratio": [0.97, 0.93],
                        "available": [True, False], "delta_p_pa": [9e4, None],
                        "before_mean_px": [0.12, np.nan], "after_mean_px": [0.1, np.nan],
                        "without_mean_mm": [0.02, np.nan], "with_mean_mm": [0.019, np.nan]})
    axes = plots.vacuum_effect(cmp)
    fig = axes[0].figure
    texts = [t.get_text() for a in axes for t in a.texts] + [t.get_text() for t in fig.texts] \
        + [fig._supxlabel.get_text() if fig._supxlabel is not None else ""]
    assert not any(t == "no run" for t in texts)
    assert len(axes[0].get_xticks()) == 1 and any("ci_B" in t for t in texts)
    plt.close("all")


def _placeholder_figure():
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(10, 3), layout="constrained")
    a.plot([0.9, 0.97], [0.4, 0.5], "o")
    a.set_xlabel("σv/σvi [-]")
    a.set_ylabel("x/c [-]")
    b.text(0.5, 0.5, "no run", ha="center", transform=b.transAxes)
    b.set_axis_off()
    c.set_xlabel("x/c [-]")                # an axes left empty
    c.set_ylabel("area [mm²]")
    return fig


def test_placeholders_are_defects_at_paper_scale_only():
    fig = _placeholder_figure()
    found = placeholder_panels(fig)
    assert any("'no run'" in s for s in found) and any("axes 2 is empty" in s for s in found)
    assert not any("placeholder" in s or "empty" in s for s in check_figure(fig))
    assert set(found) <= set(check_figure(fig, paper_scale=True))
    plt.close("all")


def test_saving_a_figure_records_its_check(tmp_path):
    from cavilib.figcheck import CHECKS_FILE, check_summary, is_paper_scale
    from cavilib.params import load
    from cavilib.stages._common import Context
    ci, paper_a = load(ROOT / "params/ci.yaml"), load(ROOT / "params/condition_A.yaml")
    assert not is_paper_scale(ci) and is_paper_scale(paper_a)
    for params, run in ((ci, "ci"), (paper_a, "A")):
        d = {k: tmp_path / run / k for k in ("data", "figures", "twin")}
        for v in d.values():
            v.mkdir(parents=True)
        ctx = Context(params, tmp_path / run, d["data"], d["figures"], d["twin"])
        good, ax = plt.subplots()
        ax.plot([0, 1], [0, 1])
        ax.set_xlabel("x/c [-]")
        ax.set_ylabel("area [mm²]")
        ctx.save(good, "04_good")
        ctx.save(_placeholder_figure(), "04_global")
        rec = json.loads((d["figures"] / CHECKS_FILE).read_text())
        assert list(rec) == ["04_global", "04_good"] and rec["04_good"] == []
        has_placeholder = any("placeholder" in s for s in rec["04_global"])
        assert has_placeholder == (run == "A"), rec
        line = check_summary(d["figures"], "04_")
        assert line == ("figure check: 2 figures ok" if run == "ci" else
                        f"figure check: 1 of 2 figures with problems (04_global; see "
                        f"{d['figures'] / CHECKS_FILE})")
        assert check_summary(d["figures"], "05_") is None
    plt.close("all")


# ------------------------------------------------------------------ the index
def _saved_stems():
    stems = set()
    for nb in sorted((ROOT / "notebooks").glob("0*.py")):
        stems |= set(re.findall(r"ctx\.save\([^,]+,\s*\"([0-9]{2}_[a-z0-9_]+)\"", nb.read_text()))
    return stems


def test_every_saved_figure_has_a_paper_counterpart():
    stems = _saved_stems()
    assert len(stems) > 15
    missing = [s for s in stems if not report.counterpart(s)]
    assert not missing, missing


def test_index_covers_every_paper_figure_and_table(tmp_path):
    stems = _saved_stems()
    for run in ("ci", "ci_B", "ci_C"):
        figs = tmp_path / run / "figures"
        figs.mkdir(parents=True)
        for s in stems:
            if run == "ci" or s.startswith(("01", "02", "03", "04")):
                (figs / f"{s}.png").write_bytes(b"png")
    cov = report.coverage(tmp_path)
    assert set(report.PAPER_ITEMS) == {f"Fig. {n}" for n in range(4, 17)} | {
        "Table 2", "Table 3", "Table 4"}
    assert all(cov[k] for k in report.PAPER_ITEMS), [k for k in report.PAPER_ITEMS if not cov[k]]
    assert "ci_B/figures/04_chordwise.png" in cov["Fig. 10"]
    assert "ci_C/figures/04_chordwise.png" in cov["Fig. 11"]
    text = report.write_index(tmp_path).read_text()
    assert "**missing**" not in text
    for item in report.PAPER_ITEMS:
        assert f"| {item} | [" in text
    # a run without B and C: Figs. 10 and 11 reported missing, not silently absent
    (tmp_path / "ci_B" / "figures" / "04_chordwise.png").unlink()
    (tmp_path / "ci_C" / "figures" / "04_chordwise.png").unlink()
    for s in stems:
        if s.startswith("04_conditions"):
            for run in ("ci", "ci_B", "ci_C"):
                p = tmp_path / run / "figures" / f"{s}.png"
                p.unlink(missing_ok=True)
    text = report.write_index(tmp_path).read_text()
    assert "| Fig. 10 | **missing**" in text


# ------------------------------------------------------------------ the showcase bubble
def test_pick_bubble_prefers_pure_isolated_typical_not_long():
    from cavilib.stages.bubbles import pick_bubble
    f = pd.DataFrame({"max_area_mm2": [10.0, 11.0, 30.0, 10.5], "has_rebound": [True] * 4,
                      "n_samples": [10, 60, 12, 11]}, index=pd.Index([1, 2, 3, 4], name="bubble"))
    # track 2 is the longest but follows two merged true bubbles (share 0.6); track 4 reads
    # its true maximum +45 %; track 1 is pure, isolated and typical
    comp = pd.DataFrame({"truth_id": [11, 12, 13, 14], "truth_share": [1.0, 0.6, 1.0, 1.0],
                         "max_area_mm2": [10.0, 11.0, 30.0, 10.5],
                         "true_max_area_mm2": [10.2, 11.0, 29.0, 7.2]}, index=f.index)
    frames = np.arange(5)
    truth = pd.concat([pd.DataFrame({"bubble_id": tid, "frame": frames, "visible": True,
                                     "x_px": 100.0 * k, "y_px": 50.0, "area_px": 30.0,
                                     "kind": "single"})
                       for k, tid in enumerate([11, 12, 13, 14, 99])], ignore_index=True)
    result = SimpleNamespace(features=f, comparison=comp, truth=truth, tracks=None,
                             max_area_feature="max_area_mm2")
    assert pick_bubble(result) == 1


def test_pick_bubble_without_truth_takes_the_most_isolated():
    from cavilib.stages.bubbles import pick_bubble
    rows = []
    # bubbles 1..8 each with a neighbour 3 px away, bubble 9 alone; all alike in size
    for b in range(1, 10):
        for fr in range(6):
            rows.append({"bubble": b, "frame": fr, "x_px": 200.0 * b, "y_px": 40.0,
                         "area_px": 12.0, "interpolated": False})
            if b != 9:
                rows.append({"bubble": 100 + b, "frame": fr, "x_px": 200.0 * b + 7.0,
                             "y_px": 40.0, "area_px": 12.0, "interpolated": False})
    tracks = pd.DataFrame(rows)
    f = pd.DataFrame({"max_area_mm2": [10.0] * 9, "has_rebound": [False] * 9,
                      "n_samples": [6] * 8 + [5]}, index=pd.Index(range(1, 10), name="bubble"))
    result = SimpleNamespace(features=f, comparison=None, truth=None, tracks=tracks,
                             max_area_feature="max_area_mm2")
    assert pick_bubble(result) == 9
