"""Stage 06 (R-P comparison) on measured-like curves made by the model with a known R0."""
import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from cavilib import features, rp_fit
from cavilib import params as P
from cavilib.synth import score
from cavilib.errors import ChainError, InputError
from cavilib.stages import rp_compare as st
from cavilib.stages._common import context

YAML = """
condition: {name: t06, sigma_ratio: 0.97, sigma_vi: 0.66, velocity_m_s: 8.0}
seed: 3
aero: {n_panels: 160}
rp: {x_end_c: 0.5, sensitivity: false}
"""


def _yaml_with(extra: str) -> str:
    """YAML with the top-level sections of ``extra`` replacing its own (a key given twice is an
    error)."""
    keys = {ln.split(":")[0] for ln in extra.splitlines() if ln and not ln.startswith(" ")}
    own = [ln for ln in YAML.splitlines() if ln.split(":")[0] not in keys]
    return "\n".join(own) + "\n" + extra


@pytest.fixture(scope="module")
def setup():
    return st.setup_from_params(P.loads(YAML))


@pytest.fixture(scope="module")
def same_r0(setup):
    """Six bubbles of R0 = 0.3 mm: noise, late first detection, gaps at collapses, rebounds."""
    rng = np.random.default_rng(42)
    return rp_fit.synthetic_tracks(np.full(6, 0.3e-3), sigma=setup.sigma(), rng=rng, setup=setup,
                               x_end_c=0.45, detect_mm2=0.8, noise_rel=0.03, noise_mm2=0.08)


@pytest.fixture(scope="module")
def result(same_r0, setup):
    return rp_fit.compare(same_r0, setup, per_bubble=False, with_sensitivity=False)


def test_population_fit_recovers_R0_and_event_positions(result, same_r0):
    s = result.summary
    assert same_r0.groupby("bubble")["x_c"].min().min() > 0.005      # detected late, not at LE
    assert s["R0_fit_mm"] == pytest.approx(0.3, rel=0.05)
    assert not s["fit_at_bound"] and s["model_cavitates"]
    assert s["n_with_collapse"] == 6
    assert abs(s["x_c_max_measured"] - s["x_c_max_model"]) < 0.01
    assert abs(s["x_c_collapse_measured"] - s["x_c_collapse_model"]) < 0.01
    # the model's growth changes concavity near the paper's 17 % of chord
    assert 0.14 < s["growth"]["x_inflection_model"] < 0.22
    # rebounds: the curves were cut at x/c = 0.45, the model's first rebound is inside
    assert s["rebounds"]["measured"]["share_with_rebound"] >= 0.8
    assert s["rebounds"]["model"]["count_within_measured_range"] >= 1
    first = s["rebounds"]["model"]["size_share_of_max"][0]
    assert s["rebounds"]["measured"]["first_size_share_of_max"]["median"] == pytest.approx(first, abs=0.1)


def test_population_R0_is_the_median_nucleus_of_a_spread_population(setup):
    """Log-normal nuclei (median 0.3 mm, s.d. of ln 0.25): the default objective finds the
    median within 5 % and the check fact holds; the former objective falls below it."""
    rng = np.random.default_rng(8)
    R0 = 0.3e-3 * np.exp(0.25 * rng.standard_normal(16))
    tr = rp_fit.synthetic_tracks(R0, sigma=setup.sigma(), rng=rng, setup=setup, x_end_c=0.45)
    res = score.rp_scores(rp_fit.compare(tr, setup, per_bubble=False, with_sensitivity=False),
                          {"R0_mm": 1e3 * R0})
    s = res.summary
    med = 1e3 * np.median(R0)
    assert s["fit_objective"] == "median_curve"
    assert s["R0_fit_mm"] == pytest.approx(med, rel=0.05)
    assert abs(s["twin_truth"]["fit_error_pct"]) < 5
    assert st.check_facts(res)["R0_fit_vs_true_median_within_20pct"]
    assert res.fit["target"]["x_c"].iloc[-1] > 0.2                  # the fit reaches the growth
    old = rp_fit.fit_population(res.tracks, res.tracks["before_collapse"],
                            dataclasses.replace(setup, fit_objective="relative_points"))
    assert old["objective"] == "relative_points" and 1e3 * old["R0_m"] < 0.97 * med


def test_per_bubble_fit_recovers_each_R0(setup):
    truth = np.array([0.2e-3, 0.3e-3, 0.45e-3])
    tr = rp_fit.synthetic_tracks(truth, sigma=setup.sigma(), rng=np.random.default_rng(5),
                             setup=setup, x_end_c=0.45)
    t = features.validate_tracks(tr)
    ev, before = features.measured_events(t)
    per = rp_fit.fit_per_bubble(t, before, setup)
    np.testing.assert_allclose(per["R0_m"].to_numpy(), truth[per["bubble"].to_numpy()], rtol=0.05)


def test_normalisation_maps_first_collapse_and_max_to_one(result):
    n, ev = result.normalised, result.events.set_index("bubble")
    assert n["bubble"].nunique() == len(ev)
    for b, g in n.groupby("bubble"):
        e = ev.loc[b]
        assert g["area_n"].max() == pytest.approx(1.0)
        assert g["x_n"].iloc[0] == pytest.approx(0.0)                 # first detection
        x_at = lambda xc: (xc - e["x_start"]) / (e["x_collapse"] - e["x_start"])  # noqa: E731
        assert x_at(e["x_collapse"]) == pytest.approx(1.0)
        # the largest area sits at the measured maximum, before x' = 1
        assert g["x_n"].iloc[int(np.argmax(g["area_n"]))] == pytest.approx(x_at(e["x_max"]))
        assert x_at(e["x_max"]) < 1.0
    m, mod = result.model_normalised, result.model
    assert m["area_n"].max() == pytest.approx(1.0, abs=1e-3)
    xn_col = (mod["x_collapse"] - mod["x_start"]) / (mod["x_collapse"] - mod["x_start"])
    assert xn_col == 1.0
    i_min = np.argmin(np.where(m["x_n"] > 0.8, m["area_n"], np.inf))  # the first collapse
    assert m["x_n"].iloc[i_min] == pytest.approx(1.0, abs=0.01)


def test_user_tracks_missing_column_is_a_clear_error(same_r0, setup, tmp_path):
    with pytest.raises(InputError, match=r"missing column\(s\) \['area_mm2'\]"):
        rp_fit.compare(same_r0.drop(columns="area_mm2"), setup)
    with pytest.raises(InputError, match="DataFrame"):
        features.validate_tracks([1, 2, 3])
    # the same through a params file naming the user's table
    path = tmp_path / "my_tracks.csv"
    same_r0.rename(columns={"x_c": "x_mm"}).to_csv(path, index=False)
    p = P.loads(_yaml_with(f"\nsource: files\nrp: {{tracks: {path.name}, sensitivity: false}}\n"),
                file=str(tmp_path / "p.yaml"), base_dir=str(tmp_path))
    ctx = context(p, str(tmp_path / "runs"))
    with pytest.raises(InputError, match=r"my_tracks.csv.*missing column\(s\) \['x_c'\]"):
        st.run(ctx)
    # no tracks at all: the chain's upstream error names notebook 05
    p2 = P.loads(YAML, file=str(tmp_path / "p2.yaml"), base_dir=str(tmp_path))
    with pytest.raises(ChainError, match="notebook 05"):
        st.run(context(p2, str(tmp_path / "runs2")))


def test_user_table_round_trip_and_files(same_r0, tmp_path):
    path = tmp_path / "tracks.csv"
    same_r0.drop(columns="t_s").to_csv(path, index=False)            # t_s is optional
    p = P.loads(_yaml_with(f"\nsource: files\nrp: {{tracks: {path.name}, per_bubble: false, sensitivity: false}}\n"),
                file=str(tmp_path / "p.yaml"), base_dir=str(tmp_path))
    res = st.run(context(p, str(tmp_path / "runs")))
    assert res.files["summary"].is_file() and res.files["fit"].is_file()
    assert res.summary["R0_fit_mm"] == pytest.approx(0.3, rel=0.05)
    assert "twin_truth" not in res.summary
    fitdoc = json.loads(res.files["fit"].read_text())
    assert fitdoc["population"]["objective"] == "median_curve"
    assert "median" in fitdoc["objective"] and fitdoc["population"]["rms_unit"] == "mm2"
    facts = st.check_facts(res)
    assert facts["model_cavitates"] and facts["fit_not_at_bound"]


def test_nominal_sigma_that_never_cavitates_is_reported(same_r0, setup):
    nominal = dataclasses.replace(setup, sigma_mode="nominal")
    assert nominal.sigma() > -nominal.cp_min and not nominal.cavitates()
    res = rp_fit.compare(same_r0, nominal, per_bubble=False, with_sensitivity=False)
    s = res.summary
    assert s["model_cavitates"] is False
    assert s["model_growth_ratio"] < 3                    # only the gas expands
    assert np.isfinite(s["fit_rmse"]) and s["fit_rmse_unit"] == "mm2"
    assert s["fit_rmse_rel"] > 2 * 0.05                   # far worse than a cavitating fit
    rp_fit.summary_table(res)
    assert st.check_facts(res)["model_cavitates"] is False


def test_measured_speed_needs_speeds(same_r0, setup):
    meas = dataclasses.replace(setup, speed="measured")
    with pytest.raises(InputError, match="speed"):
        rp_fit.compare(same_r0.drop(columns="t_s"), meas, per_bubble=False, with_sensitivity=False)
    sp = features.measured_speeds(features.validate_tracks(same_r0), chord=setup.chord)
    # local inviscid speed over the first half chord is between V and V sqrt(1 - Cp,min)
    assert np.all((sp > 8.0) & (sp < 8.0 * np.sqrt(1 - setup.cp_min)))
    feats = pd.DataFrame({"bubble": sp.index, "speed_m_s": 9.0})
    assert np.all(features.measured_speeds(same_r0, feats) == 9.0)


def test_cp_from_a_user_table(tmp_path):
    x = np.linspace(0, 1, 51)
    pd.DataFrame({"x_c": x, "cp": -0.5 * np.sin(np.pi * x) ** 0.5}).to_csv(tmp_path / "cp.csv", index=False)
    p = P.loads(_yaml_with("\naero: {source: table, table: cp.csv}\n"), file=str(tmp_path / "p.yaml"),
                base_dir=str(tmp_path))
    s = st.setup_from_params(p)
    assert s.cp_source.startswith("table") and s.cp_min == pytest.approx(-0.5)
    assert s.sigma() == pytest.approx(0.97 * 0.5)


def test_statements_on_model_made_tracks(result):
    """Tracks made by the model itself: maximum and collapse agree; the model is not larger."""
    tab = rp_fit.statements(result)
    assert {"paper", "model", "this run", "criterion", "holds"} <= set(tab.columns)
    assert tab.loc["maximum size agrees [mm2]", "holds"]
    assert tab.loc["collapse position agrees [x/c]", "holds"]
    assert not tab.loc["model larger near 10 % chord [mm2]", "holds"]
    assert tab["holds"].dtype == bool


def test_sigma_sensitivity_is_monotone(setup):
    s0 = setup.sigma()
    tab = rp_fit.sigma_sensitivity(setup, R0_mm=(0.25, 0.3), sigma=[s0 - 0.005, s0, s0 + 0.005])
    assert len(tab) == 6
    for _, g in tab.groupby("R0_mm"):
        assert np.all(np.diff(g.sort_values("sigma")["area_max_mm2"]) < 0)   # lower sigma: larger
    g = tab[tab.sigma == s0].sort_values("R0_mm")
    assert np.all(np.diff(g["area_max_mm2"]) > 0)


def test_joint_uncertainty_contains_the_truth(result):
    ju = rp_fit.joint_uncertainty(result, n_boot=30, seed=1)
    # six bubbles of R0 = 0.3 mm at the model's own sigma: the joint fit finds both
    assert ju["R0_ci95_mm"][0] - 0.02 <= 0.3 <= ju["R0_ci95_mm"][1] + 0.02
    assert abs(ju["sigma"] - result.setup.sigma()) < 3 * ju["sigma_std"] + 1e-3
    assert ju["R0_std_mm"] > 0 and ju["sigma_std"] > 0
    assert len(ju["grid"]) == 81 and ju["profile"]["rms_mm2"].min() >= 0


def test_paper_comparison_of_section_4_2(result):
    """Notebook 06's last table: every rp.* number of the paper, this run's value beside it."""
    from cavilib import paper
    vals = paper.rp_values(result.summary, result.events)
    t = paper.compare_to_paper(vals)
    assert list(t.index) == [k for k in paper.PAPER.index if k.startswith("rp.")]
    assert t.loc["rp.R0_mm", "this run"] == pytest.approx(result.summary["R0_fit_mm"], abs=1e-4)
    assert bool(t.loc["rp.R0_mm", "within"])                   # model-made bubbles of 0.3 mm
    ev = result.events
    x_end = ev.loc[ev["n_rebounds"] >= 1, "x_end"]
    assert vals["rp.rebound_end_x_c"] == pytest.approx(np.percentile(x_end, 90))
    assert vals["rp.max_area_model_over_measured"] == pytest.approx(
        result.summary["area_max_model_mm2"] / result.summary["area_max_measured_mm2"]["median"])
    assert paper.rp_values({})["rp.R0_mm"] is None               # nothing measured: no crash


def test_truth_scoring_of_rebounds_and_nuclei(result):
    """synth.score.rp_scores: the rebound count per bubble against a known truth, the fit's
    error against the true median nucleus; the input result is left as it was."""
    ev = result.events
    n_meas = ev.set_index("bubble")["n_rebounds"]
    truth = {"R0_mm": np.full(6, 0.3), "tracked": None,
             "tracked_rebounds": (n_meas + (n_meas.index == n_meas.index[0])).astype(int)}
    scored = score.rp_scores(result, truth)
    tr = scored.summary.rebounds.per_bubble_vs_truth
    assert tr["n"] == len(ev) and tr["n_fewer_than_truth"] == 1 and tr["n_more_than_truth"] == 0
    assert tr["share_equal"] == pytest.approx(1 - 1 / len(ev))
    tt = scored.summary.twin_truth
    assert tt["fit_error_pct"] == pytest.approx(100 * (result.summary.R0_fit_mm / 0.3 - 1))
    assert result.summary.twin_truth is None and result.summary.rebounds.per_bubble_vs_truth is None
    assert "twin_truth" in scored.summary and "twin_truth" not in result.summary
    assert score.rp_tracked_r0(scored) is None                     # no per-bubble fits here


def test_true_lives_sampled_like_the_camera():
    """synth.score.rp_true_tracks on a small twin: every track is one true single bubble, seen
    above the detection limit at the camera's rate, with its true nucleus and rebound count."""
    p = P.loads(YAML + "twin:\n  bubbles: {n_frames: 20}\n")
    tracks, truth = score.rp_true_tracks(p, detect_mm2=0.5)
    assert len(tracks) and tracks["area_mm2"].min() >= 0.5
    dt = tracks.groupby("bubble")["t_s"].diff().dropna()
    assert dt.min() >= 1 / p.bubbles.fps * (1 - 1e-9)             # sampled at most at the fps
    ids = tracks["bubble"].unique()
    assert set(truth["tracked"].index) == set(ids) == set(truth["tracked_rebounds"].index)
    assert truth["tracked_rebounds"].isin([0, 1]).all()
    assert 0.2 < np.median(truth["R0_mm"]) < 0.4                  # the twin's nuclei, ~0.3 mm
