"""The notebook chain: papermill execution of notebooks 01-06 into ``runs/<condition>/``.

Adding a notebook to the chain is one ``Step`` line in ``STEPS``.
"""
from __future__ import annotations

import logging
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .errors import ChainError, ParamsError
from .params import load

__all__ = ["Step", "STEPS", "NOTEBOOK_DIR", "run_chain", "select_steps", "stage_dirs"]

log = logging.getLogger(__name__)

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"


@dataclass(frozen=True)
class Step:
    """One notebook of the chain. ``twin_only_conditions``: run only for these conditions
    (the paper's time-resolved analysis is for condition A alone); empty means every condition."""

    key: str
    notebook: str
    title: str
    paper: str
    conditions: tuple[str, ...] = ()


STEPS = (
    Step("01", "01_calibration_statistics.ipynb", "Stereo calibration statistics", "§3.2, Table 2, Figs. 4-5, Table 3"),
    Step("02", "02_dewarp_residuals.ipynb", "Dewarp residuals under vacuum", "§3.3, Eq. 4, Table 3"),
    Step("03", "03_foil_cloud.ipynb", "Foil surface from laser dots", "§3.4, Fig. 6"),
    Step("04", "04_chordwise_distributions.ipynb", "Cavity areas and chordwise distributions", "§3.5.1, §4.1, Figs. 7, 9-12"),
    Step("05", "05_time_resolved_bubbles.ipynb", "Time-resolved single bubbles", "§3.5.2, §4.2, Table 4, Figs. 8, 14-16", ("A", "ci")),
    Step("06", "06_rp_comparison.ipynb", "Comparison with Rayleigh-Plesset", "§4.2, Fig. 13", ("A", "ci")),
)


def stage_dirs(run_dir: str | Path) -> dict:
    """The run folder's layout: data/, figures/, twin/ and the executed notebooks."""
    run_dir = Path(run_dir)
    out = {"run": run_dir, "data": run_dir / "data", "figures": run_dir / "figures",
           "twin": run_dir / "twin"}
    for p in out.values():
        p.mkdir(parents=True, exist_ok=True)
    return out


def select_steps(only: str | None = None, *, condition: str | None = None,
                 all_conditions: bool = False) -> list[Step]:
    """Steps named by ``only`` ("01,02" or "03-05"), else all steps that apply to ``condition``."""
    keys = [s.key for s in STEPS]
    if only:
        chosen = []
        for part in str(only).split(","):
            part = part.strip()
            if "-" in part:
                a, b = part.split("-")
                chosen += [k for k in keys if a <= k <= b]
            else:
                if part not in keys:
                    raise ParamsError(f"--only: unknown notebook {part!r}; choose from {', '.join(keys)}")
                chosen.append(part)
        return [s for s in STEPS if s.key in chosen]
    return [s for s in STEPS if all_conditions or not s.conditions or condition in s.conditions]


def run_chain(params_path: str | Path, *, only: str | None = None, out: str | Path | None = None,
              progress: Callable[[str], None] | None = print, kernel_name: str = "python3") -> list[Path]:
    """Execute the chain for one params file with papermill.

    Parameters
    ----------
    params_path : path
        The condition's params YAML.
    only : str, optional
        Notebooks to run, e.g. ``"01,02"`` or ``"03-06"``; default all that apply.
    out : path, optional
        Parent of the run folder (default ``runs/``); results go to ``out/<condition>/``.
    progress : callable
        Receives one line per notebook (``print`` by default; None for silence).

    Returns
    -------
    list of Path: the executed notebooks.

    Raises
    ------
    ChainError
        Naming the notebook, the failing cell (its first source line) and the error.
    """
    import papermill as pm
    from papermill.exceptions import PapermillExecutionError

    params_path = Path(params_path).resolve()
    params = load(params_path)  # validate before starting any kernel
    run_dir = params.run_dir(out).resolve()
    dirs = stage_dirs(run_dir)
    steps = select_steps(only, condition=params.condition.name)
    done = []
    for k, step in enumerate(steps, 1):
        src = NOTEBOOK_DIR / step.notebook
        dst = dirs["run"] / step.notebook
        t0 = time.perf_counter()
        if progress:
            progress(f"[{k}/{len(steps)}] {step.notebook} ({step.title}) ...")
        try:
            pm.execute_notebook(str(src), str(dst), kernel_name=kernel_name, progress_bar=False,
                                parameters={"params_path": str(params_path),
                                            "runs_dir": str(run_dir.parent)},
                                cwd=str(NOTEBOOK_DIR))
        except PapermillExecutionError as exc:
            first = (exc.source or "").strip().splitlines()
            first = first[0] if first else ""
            raise ChainError(f"{step.notebook} failed in cell {exc.exec_count} (`{first}`): "
                             f"{exc.ename}: {exc.evalue}\n  executed notebook: {dst}") from None
        dt = time.perf_counter() - t0
        if progress:
            progress(f"      done in {dt:.0f} s -> {dst}")
            summary = dirs["data"] / f"{step.notebook[:2]}_summary.json"  # stages 01/02: verdict
            if step.notebook[:2] in ("01", "02") and summary.is_file():
                progress(f"      verdict: {json.loads(summary.read_text()).get('verdict')}")
        done.append(dst)
    if progress:
        progress(f"data: {dirs['data']}\nfigures: {dirs['figures']}")
    return done
