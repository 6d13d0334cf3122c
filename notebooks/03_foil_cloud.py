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
# # 03 · The hydrofoil surface from laser dots
#
# *Paper §3.4 and Fig. 6; the area elements of §3.5.1.*
#
# The shape-by-silhouette of notebook 04 measures cavity areas **on the foil surface**, so the
# surface must be known in the calibrated frame of the stereo pair. The foil is machined to a NACA
# 0015 section, but under load its supports strain and its pose in the tunnel shifts by a fraction
# of a millimetre and a fraction of a degree: it must be measured, not assumed. The paper sweeps a
# laser pointer over the foil while the stereo pair films 2000 frames (§3.4): in each frame the
# dots are detected in both cameras, dewarped into the atmospheric geometry (the images are taken
# under vacuum, notebook 02), paired by the **epipolar constraint** and a **camera-to-camera
# homography**, and triangulated into a 3-D cloud (Fig. 6a) that is then smoothed into the surface
# (Fig. 6b).
#
# Smoothing here is, by default, the **rigid fit of the known section**: only the pose is
# uncertain, so five parameters (two offsets, three rotations; the spanwise offset of an extruded
# section is unobservable) are fitted to hundreds of noisy points with a robust loss and MAD
# outlier rejection. It cannot follow the noise and extrapolates correctly where dots are sparse.
# `foil.surface.method: spline` uses a smoothing spline instead, for a body whose shape is not
# known. The fitted surface is sampled on a regular grid whose points carry area elements (§3.5.1)
# and their chordwise coordinate x/c measured from the fitted leading edge.
#
# By default the video comes from the digital twin: the foil at a support-strain pose, filmed
# through the window bulged by the condition's vacuum, with speckled laser spots, a glare streak
# fixed on the window, laser light reflected onto the window, glints seen by one camera only and
# frames with the pointer off. Set `source: files` and `foil.video` to use your own frames.

# %% tags=["parameters"]
params_path: str = "../params/ci.yaml"  # the condition's params file
runs_dir: str = ""  # parent folder of the run folders (empty: runs/ beside params/)

# %%
import matplotlib.pyplot as plt
import pandas as pd

from cavilib import plots
from cavilib.stages import foil as stage
from cavilib.stages._common import context

ctx = context(params_path, runs_dir or None)
print(f"condition {ctx.params.condition.name}: source = {ctx.params.source}, "
      f"surface method = {ctx.params.foil.surface.method}; results in {ctx.run}")

# %% [markdown]
# ## Detect, dewarp, match, triangulate, fit
# Needs notebook 01 (calibration) and 02 (dewarp homographies) for the same condition. Frames in
# which a camera sees no dot are skipped and counted.

# %%
result = stage.run(ctx, progress=True)
s = result.summary
print(f"{s['n_frames']} frames, {s['n_frames_without_dots']} without a dot in both cameras; "
      f"dots found: {s['n_dots']}; matches: {s['n_matches']}; fitted points: "
      f"{s['n_points_fitted']} (rejected: {s['n_rejected_reprojection']} by reprojection, "
      f"{s['n_rejected_outliers']} as outliers)")

# %% [markdown]
# ## The epipolar + homography filter (§3.4)
# Every pair of dots (one per camera) within a frame is a candidate. The epipolar constraint keeps
# the pairs within `foil.matching.epipolar_tol_px` of each other's epipolar line; the homography
# between the cameras (estimated from the vacuum patterns in notebook 02) predicts where a dot of
# camera 1 lies in camera 2 if it were on the pattern's plane, and removes candidates farther than
# `foil.matching.homography_tol_px` from that prediction, e.g. a reflection on the window that lies
# on the epipolar line. A one-to-one assignment resolves what is left. With
# `refine_homography: true`, a second pass uses the homography refitted to the first pass's
# matches, which fits the foil's own surface better (smaller transfer distances).

# %%
pd.set_option("display.width", 160)
stage.summary_table(result)

# %%
example = stage.matching_example(result)
axes = plots.matching_frame(example)
ctx.save(axes[0].figure, "03_matching")

# %% [markdown]
# ## Fig. 6(a) analogue: the raw 3-D cloud
# Shown in the frame of the fitted foil (chordwise, spanwise, normal to the chord plane); the
# computation is in the calibrated frame, camera 1's.

# %%
ax = plots.dot_cloud(result.cloud, chord_mm=ctx.params.foil.chord_mm)
ctx.save(ax.figure, "03_cloud")

# %% [markdown]
# ## Fig. 6(b) analogue: the smoothed surface and its grid

# %%
ax = plots.foil_surface(result.grid, pose=result.pose, cloud=result.cloud,
                        chord_mm=ctx.params.foil.chord_mm)
ctx.save(ax.figure, "03_surface")
print(f"grid {s['grid_shape']} points over x/c = {s['x_c_range']}; smallest interior grid "
      f"element {s['min_area_element_mm2']:.4f} mm² (the sampling of foil.surface.dx_mm x dy_mm, "
      f"not a resolution: Table 3's resolution element, the foil area of one pixel, is computed "
      f"in notebook 04); total {s['total_area_mm2']:.0f} mm²")

# %% [markdown]
# ## Residuals of the dots to the fitted surface
# The spread is the triangulation noise of a single dot (speckle moves the centroids by a fraction
# of a pixel); a pattern in the map would betray a shape error or a calibration bias.

# %%
axes = plots.surface_residuals(result.cloud)
ctx.save(axes[0].figure, "03_residuals")
print(f"residual RMS {s['residual_rms_mm']:.3f} mm, MAD sigma {s['residual_mad_sigma_mm']:.3f} mm")

# %% [markdown]
# ## The recovered pose against the truth
# On the twin, the calibrated frame is registered to the tunnel frame by one rigid fit of the
# triangulated dots to their true positions; the fitted surface is then compared with the true one
# (RMS normal distance over the grid) and the fitted pose with the true one. The spanwise offset is
# not observable on an extruded section (the grid's span origin is the middle of the cloud).

# %%
stage.pose_table(result)

# %%
{k: s[k] for k in ("surface_rms_mm", "surface_rms_reference", "mismatch_rate")
 if k in s} | ({"pose_error": s["pose_error"]} if "pose_error" in s else {})

# %% [markdown]
# ## This run against the paper
# §3.4 gives no number of its own for the surface; the surface inherits the errors of Table 3's
# calibration and reprojection rows, shown here from notebooks 01 and 02 against the paper (an
# error is *within* when at most twice the paper's). The whole of Table 3, with the resolution
# element, is in notebook 04.

# %%
from cavilib import paper
from cavilib.io import read_json
paper.compare_to_paper(paper.calibration_values(read_json(ctx.data / "01_summary.json"))
                       | paper.dewarp_values(read_json(ctx.data / "02_summary.json")))

# %%
# NBVAL_CHECK_OUTPUT
facts = stage.check_facts(result)
print(facts)

# %%
plt.close("all")
print(f"wrote {result.files['surface']} and {result.files['summary']}")
