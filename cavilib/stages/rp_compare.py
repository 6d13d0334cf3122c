"""Stage 06: measured single bubbles against the Rayleigh-Plesset model (paper §4.2, Eqs. 6-7, Fig. 13).

A thin stage: it reads notebook 05's single-bubble tracks (``data/tracks.parquet``, per single
bubble and fast frame ``bubble, t_s, area_mm2, x_c``) or the user's own table (``rp.tracks``),
optionally ``data/bubble_features.csv`` for measured speeds; turns the params into a
:class:`cavilib.rp_fit.ModelSetup`; calls :func:`cavilib.rp_fit.compare` (the method, step by
step, is in :mod:`cavilib.rp_fit`; the measured side in :mod:`cavilib.features`); on the twin
hands the result to :mod:`cavilib.synth.score` (section 06) for the truth; and writes
``data/rp_fit.json`` and ``data/06_summary.json``.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pandas as pd

from .. import rp_fit
from ..errors import ChainError, InputError, ParamsError
from ..fluid import fluid_from_params
from ..io import read_table, write_json
from ..rp_fit import ModelSetup, RPComparison
from ._common import Context

__all__ = ["setup_from_params", "load_tracks", "run", "check_facts"]


def setup_from_params(params) -> ModelSetup:
    """The :class:`cavilib.rp_fit.ModelSetup` of a run's params (``condition``, ``fluid``,
    ``foil``, ``aero``, ``rp``).

    Cp from ``aero.source``: ``panel`` (:func:`cavilib.aero.pressure_distribution` of
    ``foil.naca`` at ``condition.alpha_deg`` with ``aero.n_panels``) or ``table`` (the CSV in
    ``aero.table``); see :func:`cavilib.rp_fit.pressure_coefficient`.
    """
    a, c, r = params.aero, params.condition, params.rp
    if a.source == "table" and not a.table:
        raise ParamsError(f"{params.path}: `aero.table`: required with `aero.source: table` "
                          "(a CSV with columns x_c, cp, optionally side)")
    cpf, cmin, xmin, src = rp_fit.pressure_coefficient(
        naca=params.foil.naca, alpha_deg=c.alpha_deg, n_panels=a.n_panels,
        table=a.table if a.source == "table" else None)
    lo, hi = r.R0_bounds_mm
    if not 0 < lo < hi:
        raise ParamsError(f"{params.path}: `rp.R0_bounds_mm`: {r.R0_bounds_mm} must be (low, high) "
                          "with 0 < low < high [mm]")
    if r.speed not in ("local", "free_stream", "measured"):
        raise ParamsError(f"{params.path}: `rp.speed`: {r.speed!r}; use local, free_stream or "
                          "measured")
    return ModelSetup(cp=cpf, cp_min=cmin, x_cp_min=xmin, cp_source=src,
                      sigma_ratio=c.sigma_ratio, sigma_vi=c.sigma_vi, velocity=c.velocity_m_s,
                      chord=params.foil.chord_mm * 1e-3,
                      fluid=fluid_from_params(params),
                      sigma_mode=r.sigma_mode, speed=r.speed, R0_bounds=(lo * 1e-3, hi * 1e-3),
                      x_end_c=r.x_end_c, rebound_ratio=r.rebound_ratio, rtol=r.rtol,
                      fit_range=r.fit_range, fit_objective=r.fit_objective, x0_c=r.x0_c,
                      complete_lives=r.complete_lives,
                      max_first_area_ratio=r.max_first_area_ratio)


def load_tracks(ctx: Context) -> tuple[pd.DataFrame, pd.DataFrame | None, list[Path]]:
    """The single-bubble tracks of the run, the features table (if any) and the input files.

    ``rp.tracks`` (a user's CSV/Parquet) wins; otherwise notebook 05's ``data/tracks.parquet``
    (single bubbles: a ``kind`` column, or ``data/bubble_features.csv``'s ``kind``).
    """
    p = ctx.params
    feats_path = ctx.data / "bubble_features.csv"
    feats = pd.read_csv(feats_path) if feats_path.is_file() else None
    if p.rp.tracks:
        path = Path(p.rp.tracks)
        try:
            tr = pd.read_parquet(path) if path.suffix in (".parquet", ".pq") else pd.read_csv(path)
        except Exception as exc:  # noqa: BLE001 - any parse failure is the user's file
            raise InputError(f"{path} (`rp.tracks`): cannot read as CSV/Parquet ({exc})") from None
        return tr, feats, [path] + ([feats_path] if feats is not None else [])
    path = ctx.data / "tracks.parquet"
    if not path.is_file():
        raise ChainError(f"{path}: not found; run notebook 05 (time-resolved bubbles) for condition "
                         f"{p.condition.name} first, or give your own tracks in `rp.tracks`")
    from ._common import check_fresh
    check_fresh(ctx, path, "05")
    tr = read_table(path)
    unscaled = [c for c in ("area_mm2", "x_c") if c not in tr.columns]
    if unscaled:        # a single-camera run of notebook 05 in pixels
        raise ChainError(f"{path}: notebook 05 ran without a scale (no {' or '.join(unscaled)}: "
                         "areas in px2 / positions in px); the R-P comparison needs areas in mm2 "
                         "and x/c: give `bubbles.scale.mm_per_px` and the foil's "
                         "`bubbles.scale.leading_edge_px` + `trailing_edge_px` (with "
                         "`foil.chord_mm`) and re-run notebook 05, or give your own tracks in "
                         "`rp.tracks`")
    if "kind" not in tr.columns and feats is not None and {"bubble", "kind"} <= set(feats.columns):
        tr = tr.merge(feats[["bubble", "kind"]], on="bubble", how="left")
    return tr, feats, [path] + ([feats_path] if feats is not None else [])


def run(ctx: Context, *, tracks: pd.DataFrame | None = None) -> RPComparison:
    """Run stage 06 and write ``data/rp_fit.json`` and ``data/06_summary.json``.

    ``tracks`` (a DataFrame) replaces the run's track files, e.g. your own table in a notebook.
    """
    p = ctx.params
    setup = setup_from_params(p)
    own = tracks is not None or bool(p.rp.tracks)
    if tracks is None:
        tracks, feats, inputs = load_tracks(ctx)
        what = str(inputs[0])
    else:
        feats, inputs, what = None, [], "tracks (DataFrame)"
    res = rp_fit.compare(tracks, setup, features=feats, per_bubble=p.rp.per_bubble,
                         with_sensitivity=p.rp.sensitivity, what=what)
    if p.is_twin and not own:         # the twin's truth is read and scored in synth only
        from ..synth import score
        res = score.rp_scores(res, score.rp_truth(p, ctx.twin, ctx.data))
    prov = ctx.provenance("06_rp_comparison", inputs=inputs, R0_fit_mm=res.summary.R0_fit_mm)
    fitdoc = {"population": {k: res.fit[k] for k in ("R0_m", "rms", "rms_unit", "rms_rel",
                                                      "objective", "n_points", "n_bubbles",
                                                      "n_grid", "x_range", "sigma", "sigma_mode",
                                                      "speed", "at_bound")},
              "objective": rp_fit.OBJECTIVE_DOC[setup.fit_objective],
              "fit_range": setup.fit_range, "R0_bounds_m": list(setup.R0_bounds),
              "cp_source": setup.cp_source, "cp_min": setup.cp_min,
              "sigma_ratio": setup.sigma_ratio, "sigma_vi": setup.sigma_vi,
              "velocity_m_s": setup.velocity, "chord_m": setup.chord,
              "fluid": {"rho": setup.fluid.rho, "p_vapour": setup.fluid.p_vapour,
                        "surface_tension": setup.fluid.surface_tension, "nu": setup.fluid.nu},
              "per_bubble": (res.per_bubble.to_dict(orient="list")
                             if res.per_bubble is not None else None)}
    files = {"fit": write_json(ctx.data / "rp_fit.json", fitdoc, provenance=prov),
             "summary": write_json(ctx.data / "06_summary.json",
                                   {"condition": p.condition.name, **res.summary.to_dict()},
                                   provenance=prov)}
    return replace(res, files=files)


def check_facts(result: RPComparison) -> dict:
    """Facts for nbval: counts and tolerance booleans that do not depend on last digits."""
    s = result.summary
    facts = {"n_bubbles_ge_3": s.n_bubbles >= 3,
             "model_cavitates": bool(s.model_cavitates),
             "R0_fit_within_0.1_1mm": 0.1 <= s.R0_fit_mm <= 1.0,
             "fit_not_at_bound": not s.fit_at_bound,
             "x_max_model_vs_measured_within_0.1": (
                 s.x_c_max_measured is not None and s.x_c_max_model is not None
                 and abs(s.x_c_max_model - s.x_c_max_measured) < 0.1),
             "collapse_after_max": (s.x_c_collapse_model or 0) > (s.x_c_max_model or 1)}
    if s.sensitivity is not None:
        facts["nominal_sigma_cavitates"] = s.sensitivity["nominal_cavitates"]
    tt = s.twin_truth or {}
    if tt.get("median_error_pct") is not None:
        facts["R0_median_vs_truth_within_50pct"] = abs(tt["median_error_pct"]) < 50
    tracked = tt.get("tracked") or {}
    if (tracked.get("per_bubble_error_pct") or {}).get("bias") is not None:
        # each bubble's R0 against its own true nucleus. The twin's bubbles are Keller-Miksis wall
        # bubbles (synth/bubble_physics.py), not the R-P model fitted here: R0 carries the
        # model-form error. Per-bubble bias, ci chain seeds 11, 12: -5.8 %, -9.8 %; threshold 20 %
        # (margin of 10 points over the largest).
        facts["per_bubble_R0_bias_within_20pct"] = abs(tracked["per_bubble_error_pct"]["bias"]) < 20
    if tt.get("fit_error_pct") is not None:
        # population fit under model mismatch: ci chain seeds 11, 12: -11.6 %, -11.8 %; on
        # KM-made tracks of 40 bubbles (seeds 1-3): -15 %, -17 %, -5 %. Threshold 20 %: a margin of
        # 8 points over the chain seeds, 3 over the worst small-sample value
        facts["R0_fit_vs_true_median_within_20pct"] = abs(tt["fit_error_pct"]) < 20
    tr = s.rebounds.per_bubble_vs_truth
    if tr:
        # rebounds from regrowth above the noise against the twin's truth (at most one per
        # bubble): ci chain seeds 11, 12: mean 0.98 / 0.95 against 1.0, the same count for 86 % /
        # 83 % of the bubbles. Thresholds: |mean difference| <= 0.2 and >= 70 % equal (margins
        # 0.15 and 13 points)
        facts["rebounds_per_bubble_vs_truth_within_0.2"] = abs(tr["measured_mean"]
                                                               - tr["true_mean"]) <= 0.2
        facts["rebound_count_equals_truth_for_70pct"] = tr["share_equal"] >= 0.7
    return facts
