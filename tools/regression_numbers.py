"""The key results of the ci runs, as a small stored table (tests/regression/ci_numbers.csv).

trackpy keeps reproducibility data so that a change which moves a result shows in a test, not
only in a commit message; this is cavilib's. Each row is one number (or short list) read from a
run's ``data/NN_summary.json`` by its dotted key.

Usage (from the repository root, after ``make test`` or ``cavilib run params/ci.yaml`` and
``cavilib run params/ci_B.yaml params/ci_C.yaml --only 01-04``)::

    python tools/regression_numbers.py            # compare runs/ with the stored table
    python tools/regression_numbers.py --write    # store the runs' numbers (say why in the commit)
    python tools/regression_numbers.py --runs /other/runs
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "tests" / "regression" / "ci_numbers.csv"

# the results a reader of the paper would quote, per stage (dotted keys into NN_summary.json)
_KEYS_01_04 = {
    "01": ["verdict", "selected_model", "n_pairs_used", "delivered.stereo_rms_px",
           "delivered.rms_px.cam1", "delivered.rms_px.cam2", "delivered.baseline_mm",
           "twin_truth.baseline_true_mm", "twin_truth.focal_length_pct",
           "twin_truth.corner_3d_rms_mm"],
    "02": ["verdict", "bulge_mm", "reprojection.with_dewarp.mean_mm",
           "reprojection.with_dewarp.max_mm", "reprojection.without_dewarp.mean_mm",
           "reprojection.without_dewarp.max_mm", "H_cam1_to_cam2.median_transfer_px",
           "n_pairs.fit", "n_pairs.test"],
    "03": ["n_matches", "mismatch_rate", "n_points_fitted", "residual_rms_mm", "surface_rms_mm",
           "min_area_element_mm2", "total_area_mm2", "pose_error.offset_mm",
           "pose_error.angle_deg", "twin_truth.surface_rms_mm"],
    "04": ["n_cavities", "kinds.cavity", "kinds.agglomerate", "extent_x_c", "collapse_region",
           "ica_tca_mean", "total_cavitation_area_mm2", "resolution_mm2",
           "area_error.median_abs_pct", "area_error.bias_pct", "segmentation_iou",
           "ica_tca_truth"],
}
_KEYS_05_06 = {
    "05": ["n_detections", "n_tracks", "n_single_bubbles", "pairing.n_pairs",
           "scale_fit.coefficient", "scale_fit.scatter_pct", "scale_fit.truth_median_error_pct",
           "position_fit.rms.x_c", "tracking_single.purity", "tracking_single.id_switches",
           "tracking_isolated_2px.completeness", "tracking_isolated_2px.id_switches",
           "feature_error_median_pct", "rebound_agreement", "n_true_single"],
    "06": ["R0_fit_mm", "fit_rmse_rel", "cp_min", "x_cp_min", "x_c_max_model",
           "x_c_max_measured", "x_c_collapse_model", "x_c_collapse_measured",
           "area_max_model_mm2", "area_max_measured_mm2", "n_bubbles",
           "rebounds.measured.mean_count", "rebounds.per_bubble_vs_truth.share_equal",
           "growth.r2_linear_model", "growth.r2_linear_measured_median",
           "twin_truth.fit_error_pct"],
}
#: run name -> stage -> keys
KEYS = {"ci": {**_KEYS_01_04, **_KEYS_05_06}, "ci_B": _KEYS_01_04, "ci_C": _KEYS_01_04}

#: numbers agree when within this relative tolerance (the SIMD level is pinned, so a run on
#: another machine gives the same bits; the margin only absorbs a last-digit libm difference)
RTOL = 1e-6


def _get(d: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            raise KeyError(dotted)
        d = d[part]
    return d


def collect(runs: Path) -> list[dict]:
    """The table's rows read from the runs' summaries.

    Raises
    ------
    FileNotFoundError
        A run's summary is missing (the run was not made).
    KeyError
        A key is not in a summary (a summary field was renamed: update KEYS and the table).
    """
    rows = []
    for run, stages in KEYS.items():
        for stage, keys in stages.items():
            path = Path(runs) / run / "data" / f"{stage}_summary.json"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: not found; make the {run} run first "
                                        f"(see tools/regression_numbers.py)")
            summary = json.loads(path.read_text())
            for key in keys:
                try:
                    value = _get(summary, key)
                except KeyError:
                    raise KeyError(f"{path}: no key {key!r}; if it was renamed, update "
                                   f"tools/regression_numbers.KEYS and the stored table") from None
                rows.append({"run": run, "stage": stage, "key": key,
                             "value": json.dumps(value, sort_keys=True)})
    return rows


def read_table(path: Path = TABLE) -> list[dict]:
    with open(path, newline="") as fh:
        return [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]


def write_table(rows: list[dict], path: Path = TABLE) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        fh.write("# key results of the ci runs; regenerate with tools/regression_numbers.py --write\n")
        w = csv.DictWriter(fh, fieldnames=["run", "stage", "key", "value"], lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _same(a, b, rtol: float) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y, rtol) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool) or not (
            isinstance(a, (int, float)) and isinstance(b, (int, float))):
        return a == b
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=rtol, abs_tol=1e-12)


def differences(stored: list[dict], now: list[dict], *, rtol: float = RTOL) -> list[str]:
    """Rows that differ between the stored table and the runs, as readable lines."""
    old = {(r["run"], r["stage"], r["key"]): json.loads(r["value"]) for r in stored}
    new = {(r["run"], r["stage"], r["key"]): json.loads(r["value"]) for r in now}
    out = []
    for k in sorted(old.keys() | new.keys()):
        if k not in new:
            out.append(f"{'/'.join(k)}: stored {old[k]!r}, no longer collected")
        elif k not in old:
            out.append(f"{'/'.join(k)}: new, {new[k]!r} (not in the stored table)")
        elif not _same(old[k], new[k], rtol):
            out.append(f"{'/'.join(k)}: stored {old[k]!r}, now {new[k]!r}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=ROOT / "runs")
    ap.add_argument("--write", action="store_true", help="store the runs' numbers as the table")
    args = ap.parse_args(argv)
    rows = collect(args.runs)
    if args.write:
        write_table(rows)
        print(f"wrote {len(rows)} numbers to {TABLE.relative_to(ROOT)}")
        return 0
    diff = differences(read_table(), rows)
    print("\n".join(diff) if diff else f"all {len(rows)} numbers as stored")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
