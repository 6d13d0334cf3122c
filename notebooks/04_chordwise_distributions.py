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
# # 04 · Cavity areas on the foil and chordwise distributions
#
# *Paper §3.5.1 and §4.1, Figs. 7, 9–12.*
#
# Each stereo frame is corrected first — lens distortion removed and the vacuum dewarping of
# notebook 02 applied, with remap maps computed once — so that the plain pinhole model holds
# (§3.5.1: "these corrections were applied to the images"). The cavities are then segmented
# (the classical front-lit segmenter by default; SAM through onnxruntime with
# `cavities.segment.method: sam`). The classical segmenter compares each frame with a reference
# image of the non-cavitating foil (`cavities.reference`, the median of frames recorded below
# inception; the twin renders such bubble-free frames), scaled by a per-frame gain for the strobe
# flicker; without a reference it falls back to a running median of `cavities.background_px`,
# which absorbs any structure larger than half its window, such as condition C's sheet. The
# foil edge, reflections and other outliers are removed by the z-score + RANSAC object filter, and the cavities are paired between the cameras by their
# centroids with the epipolar constraint and the camera-to-camera homography (§3.4). The
# **modified shape-by-silhouette** gives each cavity's area on the foil: the surface of
# notebook 03 is projected once into each camera; a surface point belongs to a cavity when it
# falls inside it in *both* views, and the cavity's area is the sum of the points' area elements.
# Two refinements over the paper's rule, both measured on the twin: every point is tested
# against each view's **sub-pixel edge** (not its nearest pixel), and the two views place **one
# joint edge** (`cavities.edge_join: mean`): the plain intersection keeps the inner of two
# independently noisy edges, which shrinks every cavity by a strip of ~0.56 edge-noise s.d.
# (about −2.5 % of area at ci size; `edge_join: intersection` restores the paper's rule).
#
# By default the frames come from the digital twin's bubble world: nuclei grown as Keller–Miksis
# wall bubbles (not the Rayleigh–Plesset model that notebook 06 fits) along the panel-method
# Cp(x) at the condition's cavitation number, filmed through the true lenses and the window
# bulged by the condition's vacuum. Set `source: files` and `cavities.video` for your own
# stereo frames.

# %% tags=["parameters"]
params_path: str = "../params/ci.yaml"  # the condition's params file
runs_dir: str = ""  # parent folder of the run folders (empty: runs/ beside params/)

# %%
import matplotlib.pyplot as plt
import pandas as pd
from IPython.display import display

from cavilib import paper, plots
from cavilib.stages import cavities as stage
from cavilib.stages._common import context

ctx = context(params_path, runs_dir or None)
print(f"condition {ctx.params.condition.name}: sigma_v/sigma_vi = {ctx.params.condition.sigma_ratio}, "
      f"source = {ctx.params.source}; executor = {ctx.params.executor.kind}; results in {ctx.run}")

# %% [markdown]
# ## Measure every stereo frame
# Per frame: correct, segment, filter, match, silhouette; the per-point occupancy is accumulated
# on the way (for I_ca/T_ca and the extent). The per-frame work runs through
# `cavilib.executor.run_frames` (serial, a process pool or Dask: `executor` in the params).
#
# One post-filter follows the matching (`off_wall` in the counts below,
# `cavities.filter.off_wall_margin_mm`): bubbles carried in the flow a few millimetres off the
# wall are seen by both cameras and stereo-matched, and their silhouettes, projected onto the
# foil, still share a few surface points, so they would count as small cavities wherever the
# flow takes them — far downstream of the collapse, where they set the extent (on condition A's
# twin: detections at x/c ≈ 0.54, beyond the truth's end). A cavity on the wall has its
# triangulated centroid within about its radius of the surface; a single cavity of equivalent
# radius R ≤ 1.5 mm whose centroid lies more than R + 0.3 mm above the foil is dropped
# (`height_mm` in `cavities.parquet`). Larger objects and agglomerates are exempt: the centroids
# of their two silhouettes need not correspond.

# %%
result = stage.run(ctx)
s = result.summary
print(f"{s['n_frames']} frames, {s['n_cavities']} matched cavities; object filter removed "
      f"{s['filter']['n_removed']} objects {dict((k, v) for k, v in s['filter'].items() if k != 'n_removed')}")

# %% [markdown]
# ## Fig. 7(a) analogue: segmentation of a stereo pair
# Filled: the objects kept by the filter; red: the objects it removed (the foil's leading edge
# against the dark tunnel, truncated objects at the border, outliers of the size–shape law).

# %%
frame = stage.busiest_frame(result)
detail = stage.frame_detail(result, frame)
axes = plots.segmentation_pair(detail["images"], detail["labels_all"], detail["labels"])
axes[0].figure.suptitle(f"frame {frame}: corrected (undistorted, dewarped) images")
ctx.save(axes[0].figure, "04_segmentation")

# %% [markdown]
# ## Fig. 7(b) analogue: cavities matched between the cameras (same colour, same cavity)

# %%
axes = plots.matching_pair(detail["images"], detail["labels"], detail["pairs"])
ctx.save(axes[0].figure, "04_matching")

# %% [markdown]
# ## Fig. 7(c) analogue: the cavities on the reconstructed foil surface

# %%
ax = plots.surface_cavities(result.job.surface["points_mm"], result.job.surface["grid_shape"],
                            detail["point_cavity"], x_c=result.job.surface["x_c"],
                            pose=stage.surface_pose(ctx), chord_mm=ctx.params.foil.chord_mm,
                            n_matched=len(detail["pairs"]))
ctx.save(ax.figure, "04_surface_cavities")

# %% [markdown]
# ## Figs. 9–11 analogue: a frame and the chordwise distribution of cavity sizes
# The median and interquartile range of the area of the single cavities (agglomerates and
# cavities cut by the image border left out, as in the paper's "without agglomeration") in
# each x/c bin, by the cavity's area-weighted centroid; the grey line includes the agglomerates.
# This condition's figure is the paper's Fig. 9 for A (σv/σvi = 0.97), Fig. 10 for B (0.93),
# Fig. 11 for C (0.89). The paper's condition A: onset between 3 and 7 % of the chord, almost
# linear growth to a maximum between 27 and 31 %, a sharp collapse by about 35 %, and
# rebounds up to 43 %; B: growth to about 36 %, collapse band near 40 %; C: single bubbles
# upstream of an agglomerate from about 22 % to 70 % of the chord.

# %%
_, dist_all = stage.distributions(result.cavities, n_bins=ctx.params.cavities.n_bins)
axes = plots.frame_and_distribution(detail["images"][0], detail["labels"][0], result.distribution,
                                    marks=stage.chordwise_marks(result), with_all=dist_all,
                                    figure_name=stage.figure_name(ctx.params.condition.name),
                                    title=f"condition {ctx.params.condition.name} "
                                          f"(σv/σvi = {ctx.params.condition.sigma_ratio})")
ctx.save(axes[0].figure, "04_chordwise")

# %%
stage.summary_table(result)

# %% [markdown]
# ## Figs. 9(b), 10(b), 11(b): the three conditions side by side
# From the runs of the conditions listed under `compare` (their own notebook 04 wrote
# `cavities.parquet`); a condition without a run is named below and left out of the figure.
# Red dashed: the paper's positions of the maximum and the collapse.

# %%
runs, missing_dist = stage.comparison_distributions(ctx, result)
axes = plots.condition_distributions(runs, paper_marks=stage.paper_marks(runs))
ctx.save(axes[0].figure, "04_conditions")
print("conditions drawn:", ", ".join(f"{n} ({r['figure']})" for n, r in runs.items()),
      "| without a run (run `cavilib run params/<name>.yaml --only 01-04`):",
      ", ".join(missing_dist) or "none")

# %% [markdown]
# ## Fig. 12 analogue: global characteristics against the cavitation number
# The total cavitation extent T_ce (from the per-point occupancy), the mean ratio of the
# instantaneous to the total cavitation area I_ca/T_ca, and the collapse region: the steepest
# drop, after its maximum, of the chordwise occupancy profile (the share of the foil covered by
# vapour at each x/c, averaged over the frames). The per-cavity median of Figs. 9–11 would put
# condition C's sheet, one cavity from 22 to 70 % of the chord, at its centroid; the occupancy
# follows the vapour to where it disappears. The median-area version is kept in the summary as
# `collapse_region_median_area`. Conditions named in `compare` appear once their
# runs exist; grey squares: the paper's values (§4.1: I_ca/T_ca ≈ 10, 25, 95 %; the extent's
# downstream end ≈ 43, 60, 78 % and the collapse ≈ 35, 40, 70 % of the chord, read from the text).

# %%
table, missing = stage.global_table(ctx, result)
axes = plots.global_characteristics(table, paper=stage.PAPER_GLOBAL)
ctx.save(axes[0].figure, "04_global")
print("conditions without a run (left out of Fig. 12):", ", ".join(missing) or "none")
table.round(3)

# %% [markdown]
# ## Scrub the frames
# With a live kernel a slider steps through the frames with the matched cavities overlaid;
# under papermill / nbval this is a static figure of the first frame.

# %%
scrubber = plots.frame_scrubber(stage.frame_getter(result), s["n_frames"])
scrubber

# %% [markdown]
# ## Against the twin's truth
# Measured cavities are matched to the true cavities (connected groups of true footprints) by
# their overlap on the surface points; the area error is taken over cavities larger than
# `cavities.min_area_mm2` that lie entirely inside the measured surface. The segmentation IoU
# compares the kept segments with the true visible bubbles, per image. `area_error.by_size` shows
# the segmenter's resolution: a front-lit bubble less than about 4 px in radius (50 px in area)
# has a bright rim thinner than the blur, and its half-contrast edge lies outside the footprint,
# so the smallest cavities read 10–20 % large at ci size (half the paper's pixels); above that
# size the areas are unbiased within about 1.5 %.

# %%
s.get("twin_truth", "no ground truth: user data")

# %% [markdown]
# ## Table 3, all rows in one place
# The calibration rows (notebook 01, held-out adjacent-corner error of the selected model), the
# total reprojection rows (notebook 02, vacuum stereo pairs with and without dewarping) and the
# resolution element, defined once (`cavilib.paper.resolution_element_mm2`): the foil area seen
# by one pixel of the coarser camera. A Table 3 error is "within" when it is at most twice the
# paper's (a smaller error is no disagreement). The resolution element depends on the image size:
# the twin at ci has half the paper's pixels in each direction, so each pixel sees about four
# times the foil area it would at paper scale.

# %%
pd.set_option("display.width", 200)
t3 = stage.table3(ctx, result)
ax = plots.table_figure(t3.set_index("quantity")[["unit", "paper", "this run", "difference",
                                                   "within"]],
                        title="Table 3: estimated procedure errors, this run against the paper")
ctx.save(ax.figure, "04_table3")
t3

# %% [markdown]
# ## This run against the paper
# Every number §4.1 gives for the conditions that have a run: the paper's value, this run's,
# the difference and whether it lies in the paper's range (`basis`: *stated* — the paper's own
# range; *approx* — "about" read as ±0.03 of the chord or ±20 %).
#
# How the twin sets the conditions (`cavilib.synth.bubbles`): the cavitation number of each
# condition drives the bubbles through the Cp(x) of the foil, so growth, maximum and collapse
# follow from σ and the pressure recovery. The nuclei reach the wall, and are first seen,
# between 3.5 and 7 % of the chord (the paper's onset, "between 3 % and 7 %"). The rebound after
# the first collapse is a cloud of fragments that keeps a share (`_REBOUND_ENERGY`) of the
# energy of the spherical model's rebound, which the asymmetric collapse on the wall
# (micro-jet, fragmentation) spends; it sets where the rebounds end (A: "up to 43 %").
# Condition C's agglomerate sheds a spanwise vortex each shedding period; a Rankine vortex core
# stays below the vapour pressure until the pressure recovery lifts it, at
# σ + Cp(x) = 2 (v_θ/V)², which places the end of the shed vortices (the paper's 78 %). Nuclei
# are released more often as σ falls.
#
# Values the twin does not reach by construction. A's downstream end (paper 43 %): the twin's
# largest bubbles collapse near x/c 0.42 and their rebound clouds travel on with the flow to
# about 0.50, the truth's extent; clouds drifting near the wall at 0.3 of the bubble's speed
# bring it to 0.45 at ci, but take B's tail to 0.52 and confuse the tracking of notebook 05
# (the clouds linger under the next bubbles), so the twin keeps the clouds with the flow.
# B's downstream end (paper ≈ 60 %): the
# paper's tail there is the horse-shoe vortices of micro-bubbles released by the agglomerates'
# collapse band near 40 % (§4.1.2); the twin has no such structures, its B tail is the rebound
# clouds, like A's. C's I_ca/T_ca (paper ≈ 95 %): the single bubbles upstream of the
# agglomerate cover only a fraction of the foil, which caps the ratio below the paper's value
# even with the agglomerate covering the rest in every frame. The table after the comparison
# gives, for every value outside the paper's range, the reason computed from this run's own
# occupancy profile and, on the twin, the truth's value (`cavilib.paper.outside_reasons`).

# %%
comparison = stage.paper_comparison(ctx, result)
comparison

# %%
with pd.option_context("display.max_colwidth", None):
    display(paper.outside_reasons(comparison, paper.compared_summaries(ctx, result.summary)))

# %%
# NBVAL_CHECK_OUTPUT
print(stage.check_facts(result))

# %%
plt.close("all")
print(f"wrote {result.files['summary']}")
