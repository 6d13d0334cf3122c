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
# # 02 · Dewarp residuals under vacuum
#
# *Paper §3.3, Eq. 4 and the total-reprojection rows of Table 3.*
#
# The tunnel is evacuated to set the cavitation number, $p_\infty = p_v + \sigma_v\,\tfrac12\rho V^2$
# (Eq. 1). The pressure difference $p_{atm} - p_\infty$ bends the PMMA window into the tunnel, the
# refraction changes and the images deform slightly, while the calibration of notebook 01 holds at
# atmospheric pressure. §3.3 corrects this with one homography per camera: with $m'$ the pattern
# corners in an image taken at atmospheric pressure and $m$ the same corners under vacuum (same
# board pose),
#
# $$ m = H\,m' \qquad \text{(Eq. 4)} $$
#
# and every vacuum point is mapped back by $m' = H^{-1} m$. The homography is checked twice:
# on **fresh** image pairs (2-D residuals $|m - m'|$ before and $|m - H m'|$ after), and by the full
# 3-D error of notebook 01 (adjacent-corner distances triangulated on stereo pattern pairs taken
# under vacuum) with and without the correction — the four "total reprojection" rows of Table 3.
# The same vacuum stereo corners, dewarped and undistorted, also give the rough camera-to-camera
# homography that notebooks 03 and 04 use to match points (§3.4).
#
# On the digital twin the window is a clamped PMMA plate that bulges by a fraction of a millimetre;
# the pattern is a 13 × 9 board of 5 mm squares (more corners over more of the field than the
# calibration board). With `source: files`, give `dewarp.images` (and optionally
# `dewarp.test_images`, `dewarp.stereo_test_images`) in the params file.

# %% tags=["parameters"]
params_path: str = "../params/ci.yaml"  # the condition's params file
runs_dir: str = ""  # parent folder of the run folders (empty: runs/ beside params/)

# %%
import matplotlib.pyplot as plt
import pandas as pd
from IPython.display import Markdown, display

from cavilib import plots
from cavilib.stages import dewarp as stage
from cavilib.stages._common import context

ctx = context(params_path, runs_dir or None)
print(f"condition {ctx.params.condition.name}: sigma_v/sigma_vi = {ctx.params.condition.sigma_ratio}, "
      f"source = {ctx.params.source}; results in {ctx.run}")

# %% [markdown]
# ## Fit the homographies and test them
# Corners are detected in every atmospheric and vacuum image (labelled as the physical board,
# checked corner by corner against the board model; a pair with a stray corner is dropped and
# named); atmospheric and vacuum images, and the two cameras' stereo images, are paired by the
# frame number in their names, and the stereo pairs pass the epipolar check of notebook 01. Per
# camera, $H$ is fitted to all corners of the fit pairs by RANSAC (which rejects mis-detected
# corners) and by least squares, and both are applied to the fresh pairs. `dewarp.method` picks
# the one later notebooks use. The **verdict** (first below) grades the residual left by $H$, the
# held-out 3-D error with dewarping and the calibration verdict of notebook 01.

# %%
result = stage.run(ctx)
s = result.summary
display(Markdown(stage.verdict_markdown(s)))

# %%
print(f"pairs: {s['n_pairs']['fit']} fit and {s['n_pairs']['test']} fresh per camera, "
      f"{s['n_pairs']['stereo']} vacuum stereo pairs; p_inf = {s['p_inf_pa']:.0f} Pa, "
      f"p_atm - p_inf = {s['delta_p_pa']:.0f} Pa, window bulge = {s['bulge_mm']} mm")

# %%
pd.set_option("display.width", 160)
stage.residual_table(s)

# %% [markdown]
# ## Residual vectors on the image, before and after
# Left: the measured displacement of each corner between the atmospheric and the vacuum image,
# $m - m'$ — the vacuum's effect *plus* the corner-detection noise of both images; middle: the
# displacement the fitted homography assigns to each corner, $H m' - m'$ (smooth: the vacuum's
# effect alone); right: what the homography leaves, $m - H m'$ (the noise). Left and right share
# one arrow scale; the middle panel has its own, stated by its key. The line under each middle
# panel compares the vacuum's displacement with the noise: at ci size the window bulges by a few
# hundredths of a pixel, well below the corner noise, so the measured vectors are noise and only
# the fitted field shows the vacuum's (smooth, radial) effect; at paper scale the displacement is
# larger. The window bulge is smooth over the small part of the window each camera sees, so a
# homography represents it well (§3.3).

# %%
axes = plots.dewarp_quiver(result.residuals, image_size=s["image_size"], estimator=s["method"])
ctx.save(axes[0, 0].figure, "02_quiver")

# %%
axes = plots.dewarp_histograms(result.residuals, estimator=s["method"])
ctx.save(axes[0].figure, "02_histograms")

# %% [markdown]
# ## Table 3, total reprojection rows
# The held-out adjacent-corner error of notebook 01 (mean of $|e|$ and largest $|e|$), on the
# stereo pattern pairs taken under vacuum, with the stage-01 calibration, once on the corners as
# detected and once on the corners dewarped with $H$. The paper: 0.016 / 0.098 mm with dewarping,
# 0.021 / 0.106 mm without.

# %%
t3 = stage.table3_rows(s)
ax = plots.table3_bars(t3)
ctx.save(ax.figure, "02_table3")
t3

# %% [markdown]
# The mean of $|e|$ mixes the random triangulation error (corner detection noise, the calibration)
# with the systematic error the vacuum adds. The signed mean isolates the latter: the bulged window
# changes the apparent scale of the scene, so the distances come out biased when the images are not
# dewarped. On the twin the error on noise-free corners through the true optics is known as well.

# %%
pd.DataFrame({k: {"signed mean [mm]": v["mean_signed_mm"], "std [mm]": v["std_mm"], "n": v["n"]}
              for k, v in s["reprojection"].items()}).T.round(5)

# %%
s.get("twin_truth", "no ground truth: user data")

# %% [markdown]
# ## The correction against the vacuum
# §3.3: the correction "acquires considerable importance in the most pronounced vacuum
# conditions, whereas when the vacuum is slight, the effects of the correction are almost
# negligible". Conditions A, B and C (σv/σvi = 0.97, 0.93, 0.89) are compared here when their
# params are listed under `compare`, from their own runs of this notebook (run the chain for each
# condition first); a condition without a run is left out of the figure and named under it.

# %%
cmp = stage.compare_conditions(ctx, result)
missing = cmp.loc[~cmp["available"], "condition"].tolist()
print("conditions without a run of notebook 02:", missing or "none")
axes = plots.vacuum_effect(cmp)
ctx.save(axes[0].figure, "02_vacuum")
cmp.round(4)

# %% [markdown]
# ## Camera-to-camera homography for matching (§3.4)
# Ideal (undistorted, dewarped) pixels of camera 1 mapped onto camera 2. The pattern moves through
# a volume, so no plane homography is exact; it only has to bring a point near its partner on the
# epipolar line, and its transfer residuals tell the matching tolerance it needs.

# %%
s["H_cam1_to_cam2"]

# %% [markdown]
# ## This run against the paper
# Table 3's total reprojection rows: the paper's value, this run's, the difference, and whether
# this run's error is within twice the paper's (`basis` *error*: a smaller error is no
# disagreement). The whole of Table 3 (with the calibration rows and the resolution element) is
# in notebook 04, the last notebook that has all its inputs.

# %%
from cavilib import paper
paper.compare_to_paper(paper.dewarp_values(s))

# %%
# NBVAL_CHECK_OUTPUT
print(stage.check_facts(result))

# %%
plt.close("all")
print(f"wrote {result.files['dewarp']} and {result.files['summary']}")
