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
from IPython.display import Markdown, display

from cavilib import plots
from cavilib.stages import calibration as stage
from cavilib.stages._common import context

ctx = context(params_path, runs_dir or None)
print(f"condition {ctx.params.condition.name}: sigma_v/sigma_vi = {ctx.params.condition.sigma_ratio}, "
      f"source = {ctx.params.source}; results in {ctx.run}")

# %% [markdown]
# ## Calibrate with the eight models and test on the held-out pairs
# The two images of a pair are matched by the frame number in their names. Each image's corners
# are labelled as the physical board (the colours of a 9 × 6 board fix its order; ChArUco markers
# with `board.type: charuco`) and checked corner by corner against the board model; each pair is
# checked against the epipolar geometry of all pairs (a reversed view is re-oriented, a pair whose
# images show two different poses is dropped). Pairs whose reprojection error stands out
# (`calibration.pairs.reject_k_median` × the median) are rejected and the rest recalibrated.
# Each model is then calibrated per camera and as a stereo pair on the calibration pairs and
# tested on the held-out ones; the selected model is refitted on all checked pairs
# (`calibration.final`), so the delivered calibration does not depend on the split.
#
# The **verdict** comes first: `ok`, `poor` or `failed`, from the stereo reprojection error, the
# size of the held-out error, the agreement of the models and the share of dropped pairs. A
# `failed` calibration is not written and stops the chain (at the end of this notebook) unless
# `calibration.accept_poor: true`.

# %%
result = stage.run(ctx, enforce=False)
display(Markdown(stage.verdict_markdown(result)))

# %%
print(f"pairs used: {result.summary['n_pairs_used']} calibration, "
      f"{result.summary['n_test_pairs_used']} held-out; board not found: "
      f"{result.summary['n_board_not_found']}; dropped: {len(result.summary['dropped_pairs'])}")

# %% [markdown]
# ## Every pair, its checks and its reprojection error
# Corner residuals are in squares (the per-corner check drops a pair above
# `calibration.corners.max_model_squares`), epipolar distances and reprojection errors in pixels.

# %%
pd.set_option("display.width", 160)
stage.pair_table(result)

# %%
ax = plots.pair_errors(result.pairs, threshold_px=result.summary["reject_threshold_px"])
ctx.save(ax.figure, "01_pair_errors")

# %% [markdown]
# ## Fig. 4 analogue: pattern corners identified in a stereo pair

# %%
img1, img2, c1, c2 = stage.example_pair(result)
axes = plots.corners_pair(img1, img2, c1, c2)
ctx.save(axes[0].figure, "01_corners")

# %% [markdown]
# ## The eight models of Table 2, side by side
# The ranking rule (`cavilib.calibration.rank_models`): disqualify models whose errors are too
# large (mean |error| above 5 % of the square, any error above half a square, or an RMS error
# three times the best model's), and those whose distribution is bimodal (Sarle's coefficient
# above 5/9) or outlier-heavy while their errors are large enough to matter (above 2 % of the
# square); score the rest by the RMS error $\sqrt{\bar e^2 + s^2}$, and among those within 5 % of
# the best take the model with the fewest coefficients. Rank 1 is the selected model.
# `calibration.select` in the params overrides it.

# %%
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
ax = plots.per_image_rms(result.selected_calibration.per_image_rms_px,
                         labels=stage.calibration_labels(result))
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
stage.enforce_verdict(result)  # a `failed` verdict stops the chain here (calibration.accept_poor)
