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
# # 05 · Time-resolved single-bubble dynamics
#
# *Paper §3.5.2, §4.2, Table 4, Figs. 8 and 14–16.*
#
# The stereo pair (1100 fps) is too slow to follow a bubble's life, which lasts a few
# milliseconds. A third camera at 11 000 fps, synchronised so that it takes ten frames per stereo
# frame (§2), resolves it; but one camera alone gives no physical measurement (the foil is curved
# and seen in perspective). The paper therefore:
#
# 1. segments every fast frame and **tracks** each bubble: a bubble's centroid is predicted from
#    its last displacement and linked to the nearest detection within a gate; a bubble missed for
#    a few frames is bridged (gap filling), and past that its life has ended (§3.5.2);
# 2. excludes **merges, splits and short lives**, keeping single bubbles. Here a merge (split)
#    needs an actual neighbour track that touches the bubble and ends (starts) within two frames
#    of an area jump up (down) it can explain: a collapsing bubble shrinks fast on its own, which
#    is no split. Tracks that touch the image border, start or end large (a life cut by an
#    undetected merge or by the video's ends: `bubbles.max_end_area_fraction`) or stay small
#    (free bubbles) are excluded too;
# 3. couples the fast camera with the stereo data: at every tenth fast frame a stereo frame
#    exists, whose cavities notebook 04 measured in mm² on the foil surface; pairing the fast
#    bubbles with those cavities gives the coefficients that turn **pixel areas into mm²** and
#    image positions into the **chordwise position** x/c, applied then to every fast frame;
# 4. measures per bubble the quantities of **Table 4** and studies their distributions and
#    correlations (§4.2).
#
# Here the fast camera is not calibrated at all: the pairing uses the synchronous frames
# themselves (a two-point similarity hypothesis checked by the bubbles' area ratios, then a
# RANSAC homography fast image → foil plane, refined by a low-order polynomial that absorbs foil
# curvature and refraction). By default the frames come from the digital twin (the rig's fast
# camera looking at the same bubbles as the stereo pair, through the bulged window, with strobe
# flicker that drops detections for 1–3 frames); set `source: files` and `bubbles.video` to
# analyse your own fast video.
#
# **One fast camera, no stereo rig.** With `source: files`, `bubbles.video` and no notebook 04
# (no `data/cavities.parquet`), this notebook runs on its own: every frame is turned by
# `bubbles.orientation` (e.g. `rot180`) so that the flow runs left to right, and the results
# stay in **pixels** (areas in px², positions in px; the features are named `max_area_px2`,
# `speed_px_s`...). `bubbles.scale` gives physical units: `mm_per_px` (areas in mm², positions in
# mm) and/or the foil's `leading_edge_px` / `trailing_edge_px` columns in the turned image
# (x/c = (x − leading)/(trailing − leading); with `foil.chord_mm` also the mm scale, unless
# `mm_from_chord: false`). `bubbles.segment` takes the same options as `cavities.segment`
# (method — `classical`, `sam` or `unet` —, thresholds, background window, `roi`, `reference`).
# `params/example_hssa1002.yaml` is a worked example on a real 18 000 fps video of sheet and
# cloud cavitation. The twin's fast camera frames the single bubbles' whole life,
# x/c ≈ 0 to 0.55 on a spanwise strip of about ±36 mm, narrower than the stereo field and at a
# finer scale per mm.
#
# The linking gate scales with the bubble's size (`bubbles.tracking.gate_min_px`,
# `gate_radius_factor`): a large bubble's centroid jumps when it changes shape or fragments at
# collapse, a small one's hardly leaves the prediction; a track never continues on a blob four
# times its area (`max_area_ratio`, with a pixel of slack on the radius, `radius_slack_px`, so
# that a 7 px collapse minimum still links to its rebound, and any detection below 0.8 of the
# bubble's own maximum so far, `rebound_area_share`: a rebound regrows from a few-pixel minimum
# but stays below the bubble's maximum), and `memory` bridges the flicker and
# the dip between collapse and rebound. A link across a large area change (a merge, a collapse,
# a rebound: `velocity_area_jump`) keeps the track's previous velocity, because there the
# centroid moves with the shape rather than with the flow. A collapsing bubble stretched
# spanwise often segments into two lobes: a detection no track takes, within the bubble's
# previous extent and of comparable size to the lobe the track took, is a fragment of the same
# bubble (`fragment_margin_px`); its area is added to the bubble's and no new track starts.

# %% tags=["parameters"]
params_path: str = "../params/ci.yaml"  # the condition's params file
runs_dir: str = ""  # parent folder of the run folders (empty: runs/ beside params/)

# %%
import matplotlib.pyplot as plt
import pandas as pd

from cavilib import features as feat
from cavilib import plots, tracking
from cavilib.stages import bubbles as stage
from cavilib.stages._common import context
from cavilib.synth import score

ctx = context(params_path, runs_dir or None)
b = ctx.params.bubbles
print(f"condition {ctx.params.condition.name}: sigma_v/sigma_vi = {ctx.params.condition.sigma_ratio}, "
      f"source = {ctx.params.source}; fast camera {b.fps:.0f} fps, one stereo frame every "
      f"{b.stereo_every} fast frames; results in {ctx.run}")

# %% [markdown]
# ## Detect, track, pair with the stereo cavities, measure
# `stage.run` segments each fast frame (`bubbles.segment`), links the detections
# (`bubbles.tracking`: gate, memory, last-displacement predictor), classifies the tracks, pairs
# the synchronous frames with `data/cavities.parquet` and computes the Table 4 features.

# %%
result = stage.run(ctx)
s = result.summary
print(f"{s['n_fast_frames']} fast frames, {s['n_detections']} detections, {s['n_tracks']} tracks, "
      f"{s['n_single_bubbles']} single bubbles; excluded: {s['n_excluded']}")
print(f"units: areas in {s['units']['area']}, positions in {s['units']['position']}"
      f"{' and x/c' if s['units']['x_c'] else ''} (scale: {s['units']['scale']})")

# %% [markdown]
# ## What the segmenter sees, and where the tracks go
# Three fast frames with the outlines of the segmented regions (`bubbles.segment`; the dashed
# box is its `roi`), and every track's centroid path on the middle one, coloured by its kind
# (single bubbles blue; merges, splits, short lives, border-cut and incomplete tracks excluded).

# %%
n_seen = s["n_fast_frames"]
detail = stage.segmentation_detail(result, ctx.params, [0, n_seen // 2, n_seen - 1])
axes = plots.segmentation_overlay(detail["images"], detail["labels"], roi=detail["roi"],
                                  titles=[f"frame {i}" for i in detail["frames"]])
ctx.save(axes[0].figure, "05_segmentation")

# %%
ax = plots.tracks_on_image(detail["images"][1], result.tracks)
ctx.save(ax.figure, "05_tracks")

# %%
axes = plots.area_tracks(result.tracks, result.units)
ctx.save(axes[0].figure, "05_area_tracks")

# %% [markdown]
# ## From pixels to mm²: the fast-stereo coupling
# Each pair is one bubble seen at the same instant by the fast camera (pixels) and by the stereo
# rig (mm² on the surface). The ratio is fitted as `log(mm²/px) = poly(x_px, y_px)`
# (`bubbles.scale_degree`): the scale changes across the image with the foil's curvature and the
# perspective. The segmenter cuts a bubble's blurred rim slightly outside its edge, which
# inflates small bubbles more than large ones, so the fit also finds that edge offset
# (`bubbles.scale_fit_edge`: `mm² = k(x, y) (√px − edge)²`). The scatter of the pairs about the
# fit is the uncertainty of a single scaled area.
#
#
# A single-camera run has no stereo pair: its scale is `bubbles.scale` (or none: pixels).

# %%
if result.scale is not None:
    table = pd.DataFrame({k: s["pairing"][k] for k in ("n_sync_frames", "n_putative",
                                                       "n_similarity_pairs", "n_ransac_inliers",
                                                       "n_pairs", "median_residual_mm")},
                         index=["pairing"]).T
else:
    table = pd.DataFrame({"single camera": s["image_scale"]}).T
table

# %%
if result.scale is not None:
    ax = plots.scale_fit_figure(result.pairs, result.scale)
    ctx.save(ax[0].figure, "05_scale_fit")

# %% [markdown]
# ## Fig. 8: the life cycle of one single bubble
# Crops of the fast frames at six instants: (a) just after inception, (b) growth, (c) maximum,
# (d) first collapse, (e) rebound, (f) final collapse.
#
#
# (Figures 8 and 14–16 need single bubbles; sheet and cloud footage may have none: then the
# per-structure table below is what there is.)

# %%
bubble = stage.pick_bubble(result) if len(result.features) else None
if bubble is not None:
    axes = plots.lifecycle_strip(plots.lifecycle_frames(result, bubble))
    ctx.save(axes[0].figure, "05_lifecycle")

# %% [markdown]
# ## Fig. 14: key events and speed of the same bubble
# The key instants (maximum, first collapse, rebound maximum, disappearance) define the Table 4
# features. The speed is the derivative of the centroid's position; it is the convection speed
# only while the bubble keeps its shape, i.e. before the collapse (shaded: unreliable).

# %%
if bubble is not None:
    life, speed, events = plots.bubble_life(result, bubble)
    axes = plots.key_events_figure(life, speed, events, units=result.units,
                                   truth_life=stage.true_life(result, bubble))
    ctx.save(axes[0].figure, "05_key_events")

# %% [markdown]
# ## Fig. 15: distributions of the Table 4 features
# On the twin, the step lines are the true features of the same bubbles (computed from the true
# paths with the same features function, from the instant each bubble becomes observable).

# %%
if len(result.features):
    axes = plots.feature_distributions(result.features,
                                       truth=score.matched_true_features(result.comparison))
    ctx.save(axes[0].figure, "05_distributions")

# %%
stage.summary_table(result)

# %% [markdown]
# ## Fig. 16: correlations, on all data and after RANSAC purification
# The paper finds only a slight link between size and lifetime and a poor one between size and
# collapse time: the external pressure and random factors (nuclei, turbulence, distance from the
# wall) matter more than the bubble's own free oscillation.

# %%
if len(result.features) >= 3:
    amax = result.max_area_feature
    matrix = feat.correlation_matrix(result.features, ransac=True, seed=ctx.params.seed)
    axes = plots.correlation_figure(result.features, result.correlations, matrix,
                                    pairs=[(amax, "collapse_time_s"), (amax, "lifetime_s"),
                                           (amax, amax.replace("max_area", "max_rebound_area"))])
    ctx.save(axes[0].figure, "05_correlations")

# %%
result.correlations.round(2)

# %% [markdown]
# ## Browse the tracks
# With a live kernel, a widget picks a single bubble and scrubs its frames; under papermill or
# nbval a static overview of every track (area against x/c) is drawn instead.

# %%
live = plots.live_kernel()
browser = plots.track_browser(result) if live and result.units["area"] == "mm2" else None
ax = plots.track_overview(result.tracks) if result.scale is not None else None

# %% [markdown]
# ## Every structure
# One row per track of any kind (`data/structures.csv`): its life, largest area, first and last
# position and mean centroid speed, in the run's units. On sheet and cloud footage these are
# the attached sheet, the shed clouds and their fragments rather than single bubbles.

# %%
structures = tracking.structure_table(result.tracks, fps=ctx.params.bubbles.fps)
structures.sort_values("max_area_px", ascending=False).head(15).round(4)

# %% [markdown]
# ## Against the twin's truth
# `tracking` scores the linking on the true bubbles whose footprints never come within the gap
# the segmenter bridges (2 × `closing_px` + 1 px) of another one in the image: those a tracker
# can follow as one object; `tracking_isolated_2px` relaxes that to 2 px (some of those merge
# in the segmented image); `tracking_single` scores the tracks kept as single bubbles and
# `tracking_all` every detection, where image merges of neighbouring bubbles also break
# identities (the paper excludes them). `id_switch_pct` is identity switches per track.
#
# The true features are computed, with the same function and options as the measured ones, from
# each true bubble's **visible life**: the frames where its true image footprint is at least
# the segmenter's detection limit (measured on the twin: the footprint size of which half are
# detected) — the paper's tracker does not see tiny bubbles either (§4.2).

# %%
pd.DataFrame({k: s.get(k) for k in ("tracking", "tracking_isolated_2px", "tracking_single",
                                    "tracking_all")}).T \
    if "tracking" in s else "no ground truth: user data"

# %%
print(s.get("true_life_definition", "no ground truth: user data"))

# %%
pd.DataFrame({"median |error| [%]": s.get("feature_error", {}),
              "median signed error [%]": s.get("feature_error_bias", {})}).round(1)

# %% [markdown]
# ## Against the paper (§4.1.1, §4.2)
# Every number the paper gives on the time-resolved single bubbles of condition A, beside this
# run's: the chordwise positions of inception, maximum, collapse and the rebounds' extent (here
# from the single bubbles' own key events), the number of single bubbles, the smallest one and
# the spread of the maximum extensions. `within` says whether this run's value lies in the
# paper's stated range (`basis`: how the range was read from the text).

# %%
paper_table = plots.bubbles_paper_table(result)
print(paper_table.attrs["note"])
paper_table

# %%
# NBVAL_CHECK_OUTPUT
for_check = stage.check_facts(result)
print(for_check)

# %%
plt.close("all")
print(f"wrote {result.files['summary']}")
