"""An index of the executed notebooks and figures of every run, naming each figure's paper twin.

``runs/index.md`` has, per run, the executed notebooks and a table figure file -> paper figure
or table, then one coverage table: every figure (Figs. 4-16) and table (Tables 2-4) of the paper
with the files that reproduce it, so that a missing one shows.
"""
from __future__ import annotations

from pathlib import Path

from .chain import STEPS
from .io import atomic_path

__all__ = ["write_index", "FIGURE_COUNTERPARTS", "PAPER_ITEMS", "counterpart", "coverage"]

#: the paper's figures and tables the chain reproduces (Figs. 1-3: photographs and sketches of
#: the set-up; Table 1: the conditions, which are the params files)
PAPER_ITEMS = tuple([f"Fig. {n}" for n in range(4, 17)] + ["Table 2", "Table 3", "Table 4"])

# figure file stem prefix -> (the paper's items, what the file shows); "{fig}" in an item is
# the condition's chordwise figure (Fig. 9 for A, 10 for B, 11 for C)
FIGURE_COUNTERPARTS = {
    "01_corners": (("Fig. 4",), "pattern corners in a stereo pair"),
    "01_error_distribution": (("Fig. 5",), "triangulation error distribution of the selected model"),
    "01_models": (("Table 2",), "distortion models compared (held-out error distributions)"),
    "01_per_image_rms": ((), "beyond the paper: per-image reprojection error (as MATLAB's calibrator shows)"),
    "01_table3": (("Table 3",), "calibration rows"),
    "01_pair_errors": ((), "beyond the paper: reprojection error per stereo pair, by file (outlier pairs rejected)"),
    "02_quiver": ((), "§3.3 dewarp residual vectors"),
    "02_histograms": ((), "§3.3 dewarp residual histograms"),
    "02_table3": (("Table 3",), "total reprojection rows"),
    "02_vacuum": ((), "§3.3 correction against vacuum"),
    "03_cloud": (("Fig. 6",), "(a) raw 3-D cloud of laser dots"),
    "03_surface": (("Fig. 6",), "(b) smoothed foil surface"),
    "03_residuals": ((), "§3.4 residuals of the dots to the fitted surface"),
    "03_matching": ((), "§3.4 epipolar + homography filter on one frame"),
    "04_segmentation": (("Fig. 7",), "(a) segmentation"),
    "04_matching": (("Fig. 7",), "(b) cavity matching"),
    "04_surface_cavities": (("Fig. 7",), "(c) cavities on the 3-D surface"),
    "04_chordwise": (("{fig}",), "a frame and the chordwise distribution (median, IQR)"),
    "04_conditions": (("Fig. 9", "Fig. 10", "Fig. 11"), "(b) panels of the conditions with a run, side by side"),
    "04_global": (("Fig. 12",), "extent, I_ca/T_ca and collapse region against sigma"),
    "04_table3": (("Table 3",), "all rows: calibration, reprojection, resolution element"),
    "05_scale_fit": ((), "§3.5.2 fast-camera area scale from the synchronous stereo pairs"),
    "05_lifecycle": (("Fig. 8",), "single-bubble life cycle"),
    "05_key_events": (("Fig. 14", "Table 4"), "key events and speed of one bubble (Table 4's characteristics)"),
    "05_distributions": (("Fig. 15", "Table 4"), "distributions of Table 4's features"),
    "05_correlations": (("Fig. 16",), "correlations, all data and RANSAC-filtered"),
    "05_segmentation": ((), "§3.5.2 single camera: segmentation overlay on a fast frame"),
    "05_tracks": ((), "§3.5.2 single camera: tracks drawn on the image"),
    "05_area_tracks": ((), "§3.5.2 single camera: structure areas against x/c and time"),
    "06_rp_area": (("Fig. 13",), "(a) measured areas with the R-P solution"),
    "06_rp_normalised": (("Fig. 13",), "(b) shifted and normalised"),
    "06_sensitivity": ((), "beyond the paper: R0 fit sensitivity, the model against sigma_eff and R0, the joint (R0, sigma_eff) fit"),
}


def _items(stem: str, condition: str) -> tuple[tuple, str]:
    from .paper import condition_letter
    for prefix, (items, text) in FIGURE_COUNTERPARTS.items():
        if stem.startswith(prefix):
            fig = {"A": "Fig. 9", "B": "Fig. 10", "C": "Fig. 11"}[condition_letter(condition)]
            return tuple(fig if i == "{fig}" else i for i in items), text
    return (), ""


def counterpart(stem: str, condition: str = "A") -> str:
    """The paper's figure/table a figure file reproduces, e.g. "Fig. 10 (a frame and ...)"."""
    items, text = _items(stem, condition)
    if not text:
        return ""
    return f"{', '.join(items)} ({text})" if items else text


def coverage(runs_dir: str | Path = "runs") -> dict:
    """{paper item: [figure files relative to runs_dir]} over every run (empty: missing)."""
    runs_dir = Path(runs_dir)
    out = {k: [] for k in PAPER_ITEMS}
    for run in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        figs = run / "figures"
        for f in sorted(figs.glob("*.png")) if figs.is_dir() else []:
            for item in _items(f.stem, run.name)[0]:
                out.setdefault(item, []).append(str(f.relative_to(runs_dir)))
    return out


def write_index(runs_dir: str | Path = "runs") -> Path:
    """Write ``<runs_dir>/index.md`` linking every executed notebook and figure."""
    runs_dir = Path(runs_dir)
    lines = ["# cavilib runs", "",
             "Executed notebooks and figures per condition; each figure names its counterpart in the paper.", ""]
    for run in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        lines += [f"## Condition {run.name}", ""]
        for step in STEPS:
            nb = run / step.notebook
            if nb.is_file():
                lines.append(f"- [{step.notebook}]({nb.relative_to(runs_dir)}) — {step.title} ({step.paper})")
        figs = sorted((run / "figures").glob("*.png")) if (run / "figures").is_dir() else []
        if figs:
            lines += ["", "| figure | paper counterpart |", "|---|---|"]
            for f in figs:
                lines.append(f"| [{f.name}]({f.relative_to(runs_dir)}) | {counterpart(f.stem, run.name)} |")
        lines.append("")
    cov = coverage(runs_dir)
    lines += ["## The paper's figures and tables", "", "| paper | files |", "|---|---|"]
    for item in PAPER_ITEMS:
        files = cov.get(item, [])
        cell = ", ".join(f"[{f}]({f})" for f in files) if files else "**missing** (no run produced it)"
        lines.append(f"| {item} | {cell} |")
    lines.append("")
    out = runs_dir / "index.md"
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return out
