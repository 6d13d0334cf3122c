"""An index of the executed notebooks and figures of every run, naming each figure's paper twin."""
from __future__ import annotations

from pathlib import Path

from .chain import STEPS
from .io import atomic_path

__all__ = ["write_index", "FIGURE_COUNTERPARTS"]

# figure file stem prefix -> the paper's figure or table it reproduces
FIGURE_COUNTERPARTS = {
    "01_corners": "Fig. 4 (pattern corners in a stereo pair)",
    "01_error_distribution": "Fig. 5 (triangulation error distribution of the selected model)",
    "01_models": "Table 2 models compared (held-out error distributions)",
    "01_per_image_rms": "per-image reprojection error (as MATLAB's calibrator shows)",
    "01_table3": "Table 3, calibration rows",
    "02_quiver": "§3.3 dewarp residual vectors",
    "02_histograms": "§3.3 dewarp residual histograms",
    "02_table3": "Table 3, total reprojection rows",
    "02_vacuum": "§3.3 correction against vacuum",
    "03_cloud": "Fig. 6(a) raw 3-D cloud of laser dots",
    "03_surface": "Fig. 6(b) smoothed foil surface",
    "03_residuals": "Fig. 6 residuals to the fitted surface",
    "03_matching": "§3.4 epipolar + homography filter on one frame",
    "04_segmentation": "Fig. 7(a) segmentation",
    "04_matching": "Fig. 7(b) cavity matching",
    "04_surface_cavities": "Fig. 7(c) cavities on the 3-D surface",
    "04_chordwise": "Figs. 9-11 chordwise distribution (median, IQR)",
    "04_global": "Fig. 12 extent, I_ca/T_ca and collapse region against sigma",
    "05_lifecycle": "Fig. 8 single-bubble life cycle",
    "05_key_events": "Fig. 14 key events and speed of one bubble",
    "05_distributions": "Fig. 15 feature distributions",
    "05_correlations": "Fig. 16 correlations",
    "06_rp_area": "Fig. 13(a) measured areas with the R-P solution",
    "06_rp_normalised": "Fig. 13(b) shifted and normalised",
    "06_sensitivity": "beyond the paper: R0 fit sensitivity",
}


def _counterpart(stem: str) -> str:
    for prefix, text in FIGURE_COUNTERPARTS.items():
        if stem.startswith(prefix):
            return text
    return ""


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
                lines.append(f"| [{f.name}]({f.relative_to(runs_dir)}) | {_counterpart(f.stem)} |")
        lines.append("")
    out = runs_dir / "index.md"
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return out
