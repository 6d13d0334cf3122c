"""The notebook chain: papermill execution of notebooks 01-06 into ``runs/<condition>/``.

Adding a notebook to the chain is one ``Step`` line in ``STEPS``.
"""
from __future__ import annotations

import contextlib
import functools
import logging
import json
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import simd
from .errors import ChainError, InterruptedRun, ParamsError
from .params import load

__all__ = ["Step", "STEPS", "NOTEBOOK_DIR", "run_chain", "select_steps", "stage_dirs",
           "runnable_steps"]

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
    """The run folder's layout: data/, figures/, twin/ and the executed notebooks.

    Raises
    ------
    OutputError
        A folder cannot be created (read-only file system, a regular file in the way, ...).
    """
    from .io import output_error
    run_dir = Path(run_dir)
    out = {"run": run_dir, "data": run_dir / "data", "figures": run_dir / "figures",
           "twin": run_dir / "twin"}
    for p in out.values():
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise output_error(p, exc) from None
    return out


def _check_writable(folder: Path) -> None:
    """Refuse a run folder that exists but cannot be written (e.g. a read-only mount)."""
    from .io import output_error
    probe = folder / f".cavilib-write-test-{os.getpid()}"
    try:
        with open(probe, "wb") as fh:
            fh.write(b"x")
    except OSError as exc:
        raise output_error(folder, exc) from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def _only_error(only, part, why):
    keys = [s.key for s in STEPS]
    return ParamsError(f"--only {only}: {part!r} {why}; give notebooks such as "
                       f"`{keys[0]},{keys[1]}` or a rising range `{keys[2]}-{keys[-1]}` "
                       f"(notebooks {', '.join(keys)})")


def select_steps(only: str | None = None, *, condition: str | None = None,
                 all_conditions: bool = False) -> list[Step]:
    """Steps named by ``only`` ("01,02" or "03-05"), else all steps that apply to ``condition``.

    Raises
    ------
    ParamsError
        An unknown notebook, a range that is not ``first-last`` with first <= last, or an empty
        selection, with the fix.
    """
    keys = [s.key for s in STEPS]
    if only is not None:
        chosen = []
        parts = [part.strip() for part in str(only).split(",")]
        if not any(parts):
            raise _only_error(only, str(only), "selects no notebook")
        for part in parts:
            if not part:
                raise _only_error(only, part, "is empty (two commas in a row?)")
            if "-" in part:
                ends = [e.strip() for e in part.split("-")]
                if len(ends) != 2:
                    raise _only_error(only, part, "is not a range `first-last`")
                a, b = ends
                for e in (a, b):
                    if e not in keys:
                        raise _only_error(only, part, f"names unknown notebook {e!r}")
                if a > b:
                    raise _only_error(only, part, f"runs backwards; write `{b}-{a}`")
                chosen += [k for k in keys if a <= k <= b]
            else:
                if part not in keys:
                    raise ParamsError(f"--only: unknown notebook {part!r}; choose from {', '.join(keys)}")
                chosen.append(part)
        return [s for s in STEPS if s.key in chosen]
    return [s for s in STEPS if all_conditions or not s.conditions or condition in s.conditions]


# the input each notebook reads from the params (source: files), and the notebook whose results it
# needs; 06 runs from 05's tracks (which need a mm2 scale: 04's stereo pairing or bubbles.scale)
# or from the user's own tracks (rp.tracks)
_NEEDS = {"01": ("calibration.images", None), "02": ("dewarp.images", "01"),
          "03": ("foil.video", "02"), "04": ("cavities.video", "03"), "05": ("bubbles.video", None)}


def _given(params, dotted: str) -> bool:
    node = params
    for part in dotted.split("."):
        node = getattr(node, part, None)
        if node is None:
            return False
    return bool(node) if isinstance(node, (dict, tuple, list)) else True


def _has_scale(params) -> bool:
    """A single camera's mm scale from params (bubbles.scale), without the stereo rig."""
    sc = params.bubbles.scale
    return sc.mm_per_px is not None or (sc.leading_edge_px is not None
                                        and sc.trailing_edge_px is not None and sc.mm_from_chord)


def runnable_steps(params) -> dict:
    """Which notebooks of the chain a params set can run, and what the others miss.

    Parameters
    ----------
    params : cavilib.params.Params

    Returns
    -------
    dict
        Notebook key ("01" ... "06") -> None when it can run, else the missing params key (with
        the notebook that needs it when it is an upstream one, e.g. ``"calibration.images (for
        01)"``). A twin (``source: twin``) runs every notebook.
    """
    out = {s.key: None for s in STEPS}
    if params.is_twin:
        return out
    for key, (need, upstream) in _NEEDS.items():
        if not _given(params, need):
            out[key] = need
        elif upstream is not None and out[upstream] is not None:
            up = out[upstream]
            out[key] = up if "(for " in up else f"{up} (for {upstream})"
    if out["05"] is None:
        from .stages.bubbles import requirements  # stage 05's own checks (e.g. both edges)
        missing = requirements(params)
        if missing:
            out["05"] = "; ".join(missing)
    if _given(params, "rp.tracks"):
        out["06"] = None
    elif out["05"] is not None:
        out["06"] = f"rp.tracks, or {out['05']} (for 05)"
    elif out["04"] is not None and not _has_scale(params):
        out["06"] = f"bubbles.scale, or {out['04']} (05's mm2 scale from 04)"
    return out


def _rerun_spec(keys: list[str]) -> str:
    """``--only`` value for these keys: a range if they are consecutive in STEPS, else a list."""
    all_keys = [s.key for s in STEPS]
    idx = [all_keys.index(k) for k in keys]
    if len(keys) == 1:
        return keys[0]
    if idx == list(range(idx[0], idx[0] + len(idx))):
        return f"{keys[0]}-{keys[-1]}"
    return ",".join(keys)


def _one_line(text) -> str:
    return " ".join(str(text).split())


class _KernelRegistry:
    """The kernel managers papermill creates (so an interrupt can shut the kernel down)."""

    managers: list = []


@functools.lru_cache(maxsize=1)
def _kernel_manager_class():
    """A kernel manager whose kernels talk over CurveZMQ-encrypted TCP when their kernelspec
    supports it (ipykernel's does; unencrypted TCP makes every kernel warn "Kernel is running over
    TCP without encryption") and that does not SIGINT an idle kernel it is shutting down
    (jupyter_client interrupts before every shutdown, which ipykernel can log as
    "ERROR | KeyboardInterrupt caught in kernel" after a successful run); the kernel is still
    asked to shut down, and killed if it does not."""
    from jupyter_client.manager import AsyncKernelManager
    from traitlets import CaselessStrEnum

    class QuietKernelManager(AsyncKernelManager):
        transport_encryption = CaselessStrEnum(["disabled", "auto", "required"],
                                               default_value="auto", config=True)

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            _KernelRegistry.managers.append(self)

        async def _async_interrupt_kernel(self):
            if self.shutting_down:
                return
            await super()._async_interrupt_kernel()

    return QuietKernelManager


def _kill_kernels(timeout_s: float = 10.0) -> None:
    """Stop the kernels of this run at once: SIGKILL to each kernel's process group (the kernel
    runs in its own session, with any worker processes it started). No kernel code runs after
    the signal, so nothing is half-written afterwards and the kernel prints nothing; results
    are written atomically, and their temporary files are removed by :func:`_remove_partial`."""
    procs = []
    for km in list(_KernelRegistry.managers):
        proc = getattr(getattr(km, "provisioner", None), "process", None)
        if proc is not None and proc.poll() is None:
            procs.append(proc)
    for proc in procs:
        with contextlib.suppress(OSError):
            if os.getpgid(proc.pid) == proc.pid:  # its own group: the kernel and its workers
                os.killpg(proc.pid, signal.SIGKILL)
            else:
                os.kill(proc.pid, signal.SIGKILL)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.wait(timeout=timeout_s)


def _remove_partial(run_dir: Path, tmp_nb: Path) -> None:
    """Delete what an interrupted notebook leaves: its temporary notebook and the temporary
    files of results it was writing (io.atomic_path's ``.<name>.<random>.tmp<suffix>``)."""
    with contextlib.suppress(FileNotFoundError):
        tmp_nb.unlink()
    for sub in ("data", "figures", ""):
        folder = run_dir / sub if sub else run_dir
        for f in folder.glob(".*.tmp*"):
            with contextlib.suppress(OSError):
                f.unlink()


class _Signals:
    """SIGINT/SIGTERM recorded (not raised) while the chain runs; the previous handlers come back
    afterwards. Outside the main thread nothing is installed."""

    def __init__(self):
        self.received = None
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.received is None:
            self.received = signum

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def _execute(pm, src: Path, tmp: Path, *, kernel_name: str, parameters: dict, sigs: _Signals):
    """papermill in a worker thread (so the kernel and its ZMQ loop never see our signals);
    returns the exception it raised, or None; on a signal, the kernel is killed first."""
    box = {}
    _KernelRegistry.managers.clear()

    def work():
        try:
            pm.execute_notebook(str(src), str(tmp), kernel_name=kernel_name, progress_bar=False,
                                parameters=parameters, cwd=str(NOTEBOOK_DIR),
                                kernel_manager_class=_kernel_manager_class())
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            box["exc"] = exc

    worker = threading.Thread(target=work, name=f"cavilib-{src.stem}", daemon=True)
    worker.start()
    killed = False
    pm_log = logging.getLogger("papermill")
    level = pm_log.level
    try:
        while worker.is_alive():
            worker.join(0.2)
            if sigs.received is not None and not killed:
                pm_log.setLevel(logging.CRITICAL + 1)  # no "Kernel died" after our own kill
                _kill_kernels()
                killed = True
    finally:
        pm_log.setLevel(level)
    return box.get("exc")


def run_chain(params_path: str | Path, *, only: str | None = None, out: str | Path | None = None,
              progress: Callable[[str], None] | None = print, kernel_name: str = "python3") -> list[Path]:
    """Execute the chain for one params file with papermill.

    Each notebook is executed to a temporary name beside its final one, fsynced and renamed into
    place when it succeeds. A failing notebook is kept as ``<name>.failed.ipynb`` (never under the
    final name) for its traceback. SIGINT or SIGTERM shuts the kernel down, removes the partial
    notebook and raises :class:`InterruptedRun` with the ``--only`` that resumes the run.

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
    ParamsError
        Invalid params or ``only``.
    OutputError
        The run folder cannot be created or written, or the disk is full.
    InterruptedRun
        SIGINT (exit code 130) or SIGTERM (143) arrived.
    """
    import papermill as pm
    from papermill.exceptions import PapermillExecutionError

    from .io import fsync_path, output_error, shareable

    params_path = Path(params_path).resolve()
    params = load(params_path)  # validate before starting any kernel
    simd.apply()  # the kernels compute with the same SIMD level on every machine
    steps = select_steps(only, condition=params.condition.name)
    if not steps:
        raise ParamsError(f"--only {only}: selects no notebook for condition "
                          f"{params.condition.name}")
    run_dir = params.run_dir(out).resolve()
    dirs = stage_dirs(run_dir)
    _check_writable(dirs["run"])
    done = []
    with _Signals() as sigs:
        for k, step in enumerate(steps, 1):
            src = NOTEBOOK_DIR / step.notebook
            dst = dirs["run"] / step.notebook
            tmp = dst.with_name(f".{dst.stem}.running.ipynb")
            failed = dst.with_name(f"{dst.stem}.failed.ipynb")
            rest = _rerun_spec([s.key for s in steps[k - 1:]])
            t0 = time.perf_counter()
            if progress:
                progress(f"[{k}/{len(steps)}] {step.notebook} ({step.title}) ...")
            if sigs.received is None:
                exc = _execute(pm, src, tmp, kernel_name=kernel_name, sigs=sigs,
                               parameters={"params_path": str(params_path),
                                           "runs_dir": str(run_dir.parent)})
            if sigs.received is not None:
                _remove_partial(dirs["run"], tmp)
                name = signal.Signals(sigs.received).name
                complete = ("; " + _span([s.key for s in steps[:k - 1]]) + " complete") if k > 1 \
                    else "; no notebook is complete"
                raise InterruptedRun(f"{name}: interrupted in notebook {step.key} of condition "
                                     f"{params.condition.name}{complete}; "
                                     f"rerun with `--only {rest}`",
                                     exit_code=128 + int(sigs.received))
            if isinstance(exc, PapermillExecutionError):
                with contextlib.suppress(OSError):
                    os.replace(tmp, failed)
                    shareable(failed)
                with contextlib.suppress(FileNotFoundError):
                    dst.unlink()  # the previous run's notebook is no longer the truth
                first = (exc.source or "").strip().splitlines()
                first = first[0] if first else ""
                fix = "" if exc.ename == "StaleError" else f"; fix it and rerun with `--only {rest}`"
                raise ChainError(f"{step.notebook} failed in cell {exc.exec_count} (`{first}`): "
                                 f"{exc.ename}: {_one_line(exc.evalue)}; executed notebook: "
                                 f"{failed}{fix}") from None
            if isinstance(exc, OSError):
                with contextlib.suppress(OSError):
                    os.replace(tmp, failed)
                raise output_error(dst, exc) from None
            if exc is not None:
                with contextlib.suppress(OSError):
                    os.replace(tmp, failed)
                raise ChainError(f"{step.notebook}: the notebook could not be executed "
                                 f"({type(exc).__name__}: {_one_line(exc)}); rerun with "
                                 f"`--only {rest}`") from None
            try:
                fsync_path(tmp)
                shareable(tmp)
                os.replace(tmp, dst)
            except OSError as err:
                with contextlib.suppress(OSError):
                    tmp.unlink()
                raise output_error(dst, err) from None
            with contextlib.suppress(FileNotFoundError):
                failed.unlink()
            dt = time.perf_counter() - t0
            if progress:
                progress(f"      done in {dt:.0f} s -> {dst}")
                summary = dirs["data"] / f"{step.key}_summary.json"  # stages 01/02: verdict
                if step.key in ("01", "02") and summary.is_file():
                    progress(f"      verdict: {json.loads(summary.read_text()).get('verdict')}")
                from .figcheck import check_summary
                line = check_summary(dirs["figures"], f"{step.key}_")
                if line:
                    progress(f"      {line}")
            done.append(dst)
    if progress:
        progress(f"data: {dirs['data']}\nfigures: {dirs['figures']}")
    return done


def _span(keys: list[str]) -> str:
    """'01' -> '01 is', ['01', '02'] -> '01–02 are' (consecutive), else '01, 03 are'."""
    if len(keys) == 1:
        return f"{keys[0]} is"
    spec = _rerun_spec(keys)
    return (spec.replace("-", "–") if "-" in spec else ", ".join(keys)) + " are"
