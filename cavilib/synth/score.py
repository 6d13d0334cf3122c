"""Scoring against the twin's truth: the only module outside the renderers that reads it.

Stages hand their measurements (arrays and DataFrames) and the twin's truth folder to the
functions here, and get back plain dicts of errors for the summary's ``twin_truth`` entry. A
run on a researcher's own files never calls this module.

One section per stage, in chain order.
"""
from __future__ import annotations

# no __all__: every function without a leading underscore is public (keeps the sections apart)

# --- 01 calibration ---------------------------------------------------------------------------


# --- 02 dewarp --------------------------------------------------------------------------------


# --- 03 foil ----------------------------------------------------------------------------------


# --- 04 cavities ------------------------------------------------------------------------------


# --- 05 bubbles -------------------------------------------------------------------------------


# --- 06 rp_compare ----------------------------------------------------------------------------
