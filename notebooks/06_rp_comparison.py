# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     notebook_metadata_filter: -jupytext.text_representation
#   kernelspec:
#     display_name: Python 3 (cavilib)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 06 · Single bubbles against the Rayleigh–Plesset model
#
# *Paper §4.2, Eqs. 6–7, Fig. 13.*
#
# Notebook 05 tracked single bubbles with the fast camera and gave each of them an area in mm² and a
# chordwise position x/c for every frame. Here those measured lives are compared with the theoretical
# behaviour of a spherical bubble: the Rayleigh–Plesset equation (Eq. 6) with an isothermal gas
# content (Eq. 7), driven by the pressure the bubble meets while it is convected over the foil,
# $p_\infty(t) = p_v + \tfrac12\rho V^2\,(\sigma + C_p(x_b(t)))$.
#
# The paper took $C_p(x)$ of NACA 0015 from Abbott & von Doenhoff and fitted the nucleus radius:
# **R0 = 0.3 mm** (a bit large compared with typical nuclei, and "likely affected by the differences
# between the measurements and the theoretical model"). It then found a good agreement in the
# maximum size, the collapse position and the extent of the rebound, with three differences: the
# model bubble starts growing earlier (around 10 % of chord it is already larger than the measured
# ones), its growth is first faster than linear with a change of concavity near **17 %** of chord
# while the measured growth is almost linear, and the model predicts **more rebounds** than the one
# mostly observed.
#
# This notebook repeats that comparison and puts numbers on each statement; it also asks what the
# paper leaves implicit: how much the fitted R0 depends on the choice of cavitation number and of
# convection speed, how strongly the model reacts to σ_eff, and how the nuclei are spread when each
# bubble gets its own R0. On the digital twin the measured bubbles come from richer physics than
# the model fitted here (`cavilib.synth.bubble_physics`: Keller–Miksis with liquid
# compressibility, a thermally damped gas, a wall-attached bubble, slip, a cloudy rebound), so the
# comparison can disagree, as it does in the paper.

# %% tags=["parameters"]
params_path: str = "../params/ci.yaml"  # the condition's params file
runs_dir: str = ""  # parent folder of the run folders; empty: runs/ beside params/

# %%
import functools

import matplotlib.pyplot as plt
import pandas as pd
from IPython.display import display

from cavilib import aero, paper, plots, rp_fit
from cavilib.stages import rp_compare as stage
from cavilib.stages._common import context
from cavilib.synth import score

ctx = context(params_path, runs_dir or None)
rpp = ctx.params.rp
print(f"condition {ctx.params.condition.name}: sigma_v/sigma_vi = {ctx.params.condition.sigma_ratio}, "
      f"source = {ctx.params.source}; sigma mode = {rpp.sigma_mode}, speed = {rpp.speed}, "
      f"fit range = {rpp.fit_range}; results in {ctx.run}")

# %% [markdown]
# ## The model's pressure and cavitation number
# $C_p(x)$ comes from the panel method of `cavilib.aero` at the condition's angle of attack (or from
# your own table: `aero.source: table`, `aero.table: cp.csv`). Its inviscid $-C_{p,min}$ is about
# 0.52, **below** the measured inception index $\sigma_{vi} = 0.66$ (the paper notes the same
# discrepancy). With the nominal $\sigma_v = 0.97 \times 0.66 = 0.64$ the pressure would never fall
# below the vapour pressure: the model bubble would only let its gas expand. The default
# (`rp.sigma_mode: inception_scaled`) keeps the distance from inception instead,
# $\sigma_{eff} = (\sigma_v/\sigma_{vi})\,(-C_{p,min})$, so that the model incepts at
# $\sigma_v/\sigma_{vi} = 1$ as the tunnel did; the nominal choice is tried in the sensitivity study.
#
# Only bubbles whose whole first life was seen enter the comparison (`rp.complete_lives`): first
# detected at no more than `rp.max_first_area_ratio` of their maximum (a track that starts at its
# maximum is a rebound or a fragment followed on its own), with a first collapse, and not a size
# outlier (an agglomerate labelled single).
#
# The bubble moves with the local inviscid surface speed $V\sqrt{1 - C_p}$ by default
# (`rp.speed`: `local`, `free_stream` or `measured`, the median of the bubbles' measured speeds).
#
# ## One R0 for all bubbles: what the single curve is fitted to
# The paper fitted one nucleus radius and drew one model curve over the whole population in mm²
# (Fig. 13(a)); it does not state the objective. Here (`rp.fit_objective: median_curve`) the model
# curve is fitted, in absolute mm², to the population's **median** area curve along the chord:
# every bubble is interpolated on a common x/c grid within its own observed range, up to its first
# collapse (`rp.fit_range`); before its first detection it is below the detection limit and keeps
# the lowest rank (leaving it out would keep only the large, early-detected bubbles). The reason it
# is the right target: before the first collapse the model area $A(x; R_0)$ grows with $R_0$ at
# every x, and a median commutes with such a monotone map,
# $\mathrm{median}_b\,A(x; R_{0,b}) = A(x; \mathrm{median}_b R_{0,b})$: the median curve is the
# model curve of the median nucleus, and the fit returns the median R0. The former objective
# (`relative_points`: each point's residual divided by its own bubble's maximum) is kept as an
# option; with a spread of sizes it over-weights the relative over-prediction of the small
# bubbles and returns a too small R0 (on the ci twin 0.21 mm against a true median of 0.30 mm).

# %%
result = stage.run(ctx)
s = result.summary
print(f"Cp: {s['cp_source']}; Cp,min = {s['cp_min']:.3f} at x/c = {s['x_cp_min']:.3f}; "
      f"model sigma = {s['sigma']:.3f} ({s['sigma_mode']})")
print(f"{s['n_single_tracked']} single bubbles tracked; {s['n_bubbles']} with a complete first life "
      f"are compared (excluded: {s['n_excluded']}); "
      f"fitted R0 = {s['R0_fit_mm']:.3f} mm (paper: 0.3 mm; objective {s['fit_objective']}), "
      f"fit RMSE = {s['fit_rmse']:.3f} {s['fit_rmse_unit']} ({100 * s['fit_rmse_rel']:.1f} % of "
      f"the target's maximum), from {s['fit_n_points']} points")

# %% [markdown]
# Is the panel method's $C_p$ converged where the bubbles incept (x/c 0.005–0.025)? The run's
# panel count against 200 panels and against twice the run's, the same method with the same
# leading-edge (cosine) clustering: the largest $C_p$ difference there, $C_{p,min}$ and its
# position (tests/test_aero.py checks the default within 0.005 of four times the panels).

# %%
if ctx.params.aero.source == "panel":
    n_run = ctx.params.aero.n_panels + ctx.params.aero.n_panels % 2
    display(aero.cp_convergence(ctx.params.foil.naca, ctx.params.condition.alpha_deg,
                                n_panels=(200, n_run), n_reference=2 * n_run).round(4))

# %% [markdown]
# ## Fig. 13(a): measured areas along the chord and the R–P solution
# Every measured single bubble is a thin line, their median the bold line (each bubble counts only
# where it was observed), and the model for the fitted R0 is red. Dashed: the maxima; dotted: the
# first collapses (black: median of the measured bubbles, from `cavilib.features.curve_events` on each
# curve; red: the model). The open circle marks where the model's growth changes concavity. The
# dashed line is the fit's target, the median before the first collapse with undetected bubbles at
# the lowest rank, over the grid where at least 90 % of the bubbles are accounted for.

# %%
ax = plots.rp_area(result.tracks, result.median, result.model, events=result.events,
                   fit_target=result.fit["target"])
ctx.save(ax.figure, "06_rp_area")

# %% [markdown]
# ## The comparison in numbers
# The paper's statements, one row each: where the maximum and the first collapse fall, the maximum
# size, the size at 10 % of chord (is the model "anticipated"?), the linearity of the growth (R² of
# a straight line from the first detection to the maximum), the model's change of concavity, and
# the rebounds (count up to `rp.x_end_c` and size of the first one relative to the maximum).

# %%
pd.set_option("display.width", 160)
rp_fit.summary_table(result)

# %% [markdown]
# ## The paper's statements, measured
# Each statement of §4.2 as a row: the paper's wording, the model's value, this run's measured
# value (median over the compared bubbles), the criterion and whether it holds here. On the twin
# the bubbles do **not** live by the model under test: they are Keller–Miksis wall bubbles with a
# thermally damped gas, an image-bubble wall, slip and a cloudy rebound
# (`cavilib.synth.bubble_physics`), so the statements can fail, and the fitted R0 carries the
# model-form error (its bias against the twin's true nuclei is printed below the table).

# %%
rp_fit.statements(result)

# %%
tt = s.get("twin_truth")
if tt and tt.get("fit_error_pct") is not None:
    print(f"R0 under model mismatch: fitted {tt['R0_fit_mm']:.3f} mm against the twin's true median "
          f"nucleus {tt['R0_true_mm']['median']:.3f} mm: bias {tt['fit_error_pct']:+.1f} %")
print("rebounds per bubble, measured against the twin's truth:",
      s["rebounds"].get("per_bubble_vs_truth", "no truth (user data)"))

# %% [markdown]
# ## The model-form error alone (twin only)
# The R0 fitted above errs for two reasons: the twin's bubbles are not R–P bubbles (model form),
# and their areas were measured from rendered images (imaging and segmentation). The twin's own
# single-bubble lives, sampled at the fast camera's rate with its noise but without images
# (`cavilib.synth.score.rp_true_tracks`), fitted the same way, give the model-form part alone.

# %%
if ctx.params.is_twin and tt:
    true_tracks, true_nuclei = score.rp_true_tracks(ctx.params, twin_dir=ctx.twin)
    alone = score.rp_scores(rp_fit.compare(true_tracks, result.setup, per_bubble=False,
                                           with_sensitivity=False), true_nuclei)
    print(f"R0 fitted to {alone.summary.n_bubbles} true lives: {alone.summary.R0_fit_mm:.3f} mm, "
          f"bias {alone.summary.twin_truth['fit_error_pct']:+.1f} % (model form alone); "
          f"from the images: {tt['fit_error_pct']:+.1f} %")
else:
    print("no truth: user data")

# %% [markdown]
# ## Fig. 13(b): shifted and normalised
# As in the paper, the area is divided by each bubble's maximum and the position is shifted and
# scaled by the first collapse (rebounds excluded):
# $x' = (x - x_{start})/(x_{collapse} - x_{start})$, with $x_{start}$ the position of the bubble's
# **first detection** and $x_{collapse}$ its first collapse. The model is "detected" where its area
# first reaches the median measured share of the maximum at first detection (printed below), so both
# curves start from a comparable size: $x' = 0$ at detection, $x' = 1$ at the first collapse,
# $A/A_{max} = 1$ at the maximum.

# %%
ax = plots.rp_normalised(result.normalised, result.median_normalised, result.model_normalised)
ctx.save(ax.figure, "06_rp_normalised")
g = s["growth"]
print(f"model detected at A >= {g['model_start_ratio']:.3f} A_max (x/c = {g['x_start_model']:.3f}); "
      f"measured first detection: median x/c = {g['x_start_measured_median']:.3f}; "
      f"{s['n_normalised']} bubbles normalised")

# %% [markdown]
# ## Rebounds
# The paper: "only one rebound is observed in most of the experiments while more rebounds are
# predicted by the model". A measured rebound is a minimum after the maximum followed by a
# **regrowth** larger than four times the track's own area noise (estimated from its second
# differences, `cavilib.features.rebound_count`) and larger than `rp.rebound_ratio` of the maximum;
# frames in which the bubble was not detected are dropped, never counted as area 0, so detection
# gaps cannot invent rebounds.

# %%
reb = s["rebounds"]
pd.DataFrame({
    "model": [reb["model"]["count"], reb["model"]["count_within_measured_range"],
              (reb["model"]["size_share_of_max"] or [None])[0]],
    "measured": [reb["measured"]["mean_count"], reb["measured"]["share_with_rebound"],
                 reb["measured"]["first_size_share_of_max"]["median"]]},
    index=["rebounds (model count / measured mean count)",
           "model: within the measured range / measured: share with a rebound",
           "first rebound / maximum area (measured: median)"]).round(3)

# %% [markdown]
# ## One R0 per bubble
# The population fit gives one R0 for all bubbles, as in the paper. Fitting each bubble on its own
# (same objective, its own points; with `rp.speed: measured` at its own speed) gives the spread of
# nuclei that the single value hides, a first step towards the "nuclei spectrum" the paper says
# would be needed. On the twin, the true R0 of its single bubbles is drawn too.
#
# Two cautions. An area curve does not separate the nucleus size from the local cavitation number
# the bubble meets (turbulent pressure fluctuations) nor from where its gas content was set
# (`rp.x0_c`, the model nucleus is in equilibrium there): the per-bubble R0 is an *effective*
# nucleus. On the twin each tracked bubble's fitted R0 is compared with its own true nucleus
# (`twin_truth.tracked`, through notebook 05's link of tracks to true bubbles). The twin's
# bubbles are not Rayleigh–Plesset bubbles (Keller–Miksis, thermal gas, wall, slip: see above),
# so the recovered R0 carries the model-form error: at ci size the population R0 came out about
# 12 % below the true median nucleus and the per-bubble values about 6 % below their own nuclei,
# scattered by about ±25 % (the turbulent σ and speed spread that the area curve folds into R0).
# With `rp.fit_objective: relative_points` the population R0 would fall further below.

# %%
truth = result.truth["R0_mm"] if result.truth else None
ax = plots.r0_histogram(1e3 * result.per_bubble["R0_m"], truth_mm=truth, fit_mm=s["R0_fit_mm"])
ctx.save(ax.figure, "06_sensitivity_r0_per_bubble")
ax = plots.r0_vs_truth(score.rp_tracked_r0(result))
ctx.save(ax.figure, "06_sensitivity_r0_vs_truth")
{"per_bubble_R0_mm": s["per_bubble_R0_mm"], "twin_truth": s.get("twin_truth", "no ground truth: user data")}

# %% [markdown]
# ## Beyond the paper: how much does the fitted R0 depend on the model's choices?
# The same population fit for both cavitation numbers and every convection-speed model. With the
# nominal σ the model does not cavitate (σ ≥ −Cp,min, hatched bars): the fit can only make the gas
# nucleus larger to reach the measured size, and the RMSE shows how poorly a non-cavitating bubble
# follows the measured growth and collapse.

# %%
axes = plots.rp_sensitivity(result.sensitivity)
ctx.save(axes[0].figure, "06_sensitivity")
result.sensitivity.round(3)

# %% [markdown]
# ## How sensitive is the model to σ_eff?
# The model's maximum area and first-collapse position against the cavitation number, for a few
# nuclei: near inception a change of σ_eff by 0.01 changes the maximum area by a factor of
# several. The fitted R0 therefore cannot be separated from σ_eff: the joint fit below fits both
# to the median curve and gives their uncertainty by a bootstrap over the bubbles.

# %%
sens_sigma = rp_fit.sigma_sensitivity(result.setup)
axes = plots.rp_sigma_sensitivity(sens_sigma, sigma_eff=s["sigma"])
ctx.save(axes[0].figure, "06_sensitivity_sigma")

# %%
joint = rp_fit.joint_uncertainty(result, n_boot=100, seed=ctx.params.seed)
axes = plots.rp_joint_fit(joint)
ctx.save(axes[0].figure, "06_sensitivity_joint")
{k: joint[k] for k in ("R0_mm", "R0_std_mm", "R0_ci95_mm", "sigma", "sigma_std", "sigma_ci95",
                       "corr", "n_boot")}

# %% [markdown]
# ## Try it yourself
# In JupyterLab a panel appears here: an R0 slider and the σ choice redraw the model over the
# measurements. Under papermill and nbval (headless runs) a static figure shows the model for half
# and twice the fitted R0 instead. The rule (`cavilib.plots.live_kernel`): `CAVILIB_WIDGETS=1`/`0`
# forces it; otherwise widgets are built only in a live IPython kernel whose cell was sent by a
# front-end that allows stdin — JupyterLab does, papermill and nbval never do.

# %%
if plots.live_kernel():
    display(plots.rp_widget(result.tracks, result.median, functools.partial(rp_fit.model_for, result),
                            R0_mm=round(s["R0_fit_mm"], 3), events=result.events))
else:
    ax = plots.rp_area(result.tracks, result.median, result.model, events=result.events,
                       title="Model for 0.5x and 2x the fitted R0 (static: no live front-end)",
                       extra_models=[(f"R0 = {f * s['R0_fit_mm']:.3f} mm",
                                      rp_fit.model_for(result, f * s["R0_fit_mm"]))
                                     for f in (0.5, 2.0)])
    plt.show()

# %% [markdown]
# ## This run against the paper's numbers (§4.2)
# Every number §4.2 gives for the single bubbles and the R-P fit, with the range it is held against
# (`cavilib.paper.PAPER`: the paper's own range, or ±20 % / ±0.03 x/c of an "approximately"
# value). The bubbles' positions are the medians over the compared bubbles, held against
# condition A's §4.1.1 values, with which the paper says the model agrees; the end of the rebounds
# is where 90 % of the rebounding bubbles were last seen; the model's concavity change and its
# rebound count are the model's, the rest are measured.

# %%
paper.compare_to_paper(paper.rp_values(s, result.events))

# %%
# NBVAL_CHECK_OUTPUT
facts = stage.check_facts(result)
print(facts)

# %%
plt.close("all")
print(f"wrote {result.files['summary']} and {result.files['fit']}")
