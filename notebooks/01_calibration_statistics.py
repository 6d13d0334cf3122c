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
# # 01 · Stereo calibration statistics
#
# *Paper §3.1–3.2, Table 2, Figs. 4–5 and the calibration rows of Table 3.*
#
# The stereo pair looks at the foil through air, PMMA and water. The pinhole model with lens
# distortion terms is only an approximation of that ray path (§3.1, Fig. 3): the window changes the
# apparent focal length and shifts the optical centre. The paper therefore calibrates with each of
# the eight combinations of distortion models of Table 2 and chooses between them on a **held-out**
# set of pattern images: every held-out pair is triangulated, and each distance between adjacent
# corners is compared with the true square (5 mm). The mean of these errors is not enough to choose;
# their spread, their shape and their outliers count too (§3.2).
#
# By default the images come from the digital twin (rendered through the true lens and window,
# with noise, blur and uneven light); set `source: files` and `calibration.images` in the params
# file to run the same analysis on your own pattern images.

# %% tags=["parameters"]
params_path: str = "../params/ci.yaml"  # the condition's params file
runs_dir: str = ""  # parent folder of the run folders (empty: runs/ beside params/)

# %%
import matplotlib.pyplot as plt
import pandas as pd

from cavilib import plots
from cavilib.stages import calibration as stage
from cavilib.stages._common import context

ctx = context(params_path, runs_dir or None)
print(f"condition {ctx.params.condition.name}: sigma_v/sigma_vi = {ctx.params.condition.sigma_ratio}, "
      f"source = {ctx.params.source}; results in {ctx.run}")

# %% [markdown]
# ## Calibrate with the eight models and test on the held-out pairs
# Corner detection skips images where the board is not found and counts them; each model is
# calibrated per camera and then as a stereo pair (`stereoCalibrate` refines the intrinsics).

# %%
result = stage.run(ctx)
print(f"pairs used: {result.summary['n_pairs_used']} calibration, "
      f"{result.summary['n_test_pairs_used']} held-out; board not found: "
      f"{result.summary['n_board_not_found']}")

# %% [markdown]
# ## Fig. 4 analogue: pattern corners identified in a stereo pair

# %%
img1, img2, c1, c2 = stage.example_pair(result)
axes = plots.corners_pair(img1, img2, c1, c2)
ctx.save(axes[0].figure, "01_corners")

# %% [markdown]
# ## The eight models of Table 2, side by side
# The ranking rule (`cavilib.calibration.rank_models`): disqualify bimodal (Sarle's coefficient
# above 5/9) or outlier-heavy distributions, rank the rest by the RMS error
# $\sqrt{\bar e^2 + s^2}$, and among those within 5 % of the best take the model with the fewest
# coefficients. `calibration.select` in the params overrides it.

# %%
pd.set_option("display.width", 160)
table = stage.summary_table(result)
table

# %%
ax = plots.model_comparison({m: e["error_pct"] for m, e in result.errors.items()},
                            selected=result.selected)
ctx.save(ax.figure, "01_models")

# %% [markdown]
# ## Fig. 5 analogue: the error distribution of the selected model

# %%
sel = result.selected
ax = plots.error_distribution(result.errors[sel]["error_pct"],
                              model_name=f"model {sel} ({result.selected_calibration.model_name})")
ctx.save(ax.figure, "01_error_distribution")

# %% [markdown]
# ## Per-image reprojection error of the calibration pairs

# %%
ax = plots.per_image_rms(result.selected_calibration.per_image_rms_px)
ctx.save(ax.figure, "01_per_image_rms")

# %% [markdown]
# ## Table 3, calibration rows
# The paper reports a mean calibration error of 0.016 mm (0.32 %) and a maximum of 0.095 mm
# (1.89 %). On the twin the error against the truth is also known: the RMS distance of the
# triangulated held-out corners to their true 3-D positions after one rigid registration. (With
# the window in place, the calibrated camera is the *virtual* camera the window makes, so its
# focal length differs from the lens' by design.)

# %%
t3 = stage.table3_rows(result)
ax = plots.table_figure(t3, title="Table 3: calibration error (selected model)")
ctx.save(ax.figure, "01_table3")
t3

# %%
result.summary.get("twin_truth", "no ground truth: user data")

# %%
# NBVAL_CHECK_OUTPUT
for_check = stage.check_facts(result)
print(for_check)

# %%
plt.close("all")
print(f"wrote {result.files['summary']}")
