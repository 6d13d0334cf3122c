"""Run independent per-frame work serially, in a process pool, or on a Dask cluster.

Every stage keeps its per-frame (or per-chunk) work a picklable top-level function of one item,
so the same code runs unchanged in a notebook, in a local pool or on a cluster::

    results = run_frames(measure_chunk, chunks, executor={"kind": "process", "workers": 2})

Results always come back in the order of ``items``, and are identical whichever backend ran them.

Executor specification (a dict, e.g. the ``executor`` block of a params file):

``kind``
    ``"serial"`` (default), ``"process"`` (``concurrent.futures.ProcessPoolExecutor``, workers
    forked from a ``forkserver`` that has imported cavilib once, ``spawn`` where the OS has no
    fork server; both safe with OpenCV/BLAS threads) or ``"dask"``
    (``dask.distributed``).
``workers``
    Number of worker processes (default 2).
``address``
    Dask scheduler address (``"tcp://host:8786"``); None starts a ``LocalCluster`` with
    ``workers`` single-threaded worker processes and closes it afterwards.
``chunksize``
    Items sent to a worker at a time (default 1); larger values cut overhead for cheap items.
    Stages send chunks of frames as items (``cavities.chunk_frames``, 50 fast frames in stage
    05), each well above 100 ms of work, so the pools' overhead stays small.

Setup shipped once: the per-frame work of a stage needs a setup that is costly to build (maps,
projections, reference backgrounds, the twin's ray tables) and identical for every frame. Pass
it as ``setup=``: ``func`` is then called as ``func(item, setup)``. The caller builds it once;
the process pool pickles it once and each worker unpickles it once, in the pool's initializer;
on Dask it is scattered to every worker once (``broadcast=True``) and the tasks refer to it.
No worker builds it again, and the items stay small (frame ranges)::

    setup = build_setup(job)                       # once, in the caller
    results = run_frames(measure, [(0, 50), (50, 100)], setup=setup,
                         executor={"kind": "process", "workers": 2})

Progress: with ``progress=True`` a ``tqdm.auto`` bar counts the items as they complete (a
widget in JupyterLab, a line on stderr in a terminal or in the papermill log); stages 04 and
05 show it by default.

An existing Dask cluster (many conditions on a multi-node cluster, unchanged code): start a
scheduler and workers, e.g. ``dask scheduler`` on one node and ``dask worker
tcp://sched:8786 --nthreads 1`` on each node (one thread per worker: the per-frame work is
single-threaded numpy/OpenCV), then point the params at it::

    executor: {kind: dask, address: "tcp://sched:8786"}

or from Python ``run_frames(func, items, executor={"kind": "dask", "address":
"tcp://sched:8786"})``. Every worker must import the same cavilib and read the same run
folder (a shared file system), since the twin's parts and the inputs are read from disk.
"""
from __future__ import annotations

import logging
import multiprocessing
import pickle
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterable

from .errors import ParamsError

__all__ = ["run_frames", "executor_spec", "EXECUTOR_KINDS"]

log = logging.getLogger(__name__)

EXECUTOR_KINDS = ("serial", "process", "dask")
_KEYS = {"kind", "workers", "address", "chunksize"}


def executor_spec(executor: dict | None) -> dict:
    """Validate an executor specification and fill in the defaults.

    Parameters
    ----------
    executor : dict or None
        ``{"kind": ..., "workers": ..., "address": ..., "chunksize": ...}``; None is serial.

    Returns
    -------
    dict with all four keys.

    Raises
    ------
    ParamsError
        Unknown key, unknown kind, or a non-positive worker count / chunk size.
    """
    if executor is None:
        executor = {}
    if not isinstance(executor, dict):
        raise ParamsError(f"`executor` must be a dict like {{'kind': 'process', 'workers': 2}} or "
                          f"None; got {type(executor).__name__}")
    unknown = sorted(set(executor) - _KEYS)
    if unknown:
        raise ParamsError(f"unknown key(s) executor.{unknown[0]}" + (
            f" (and {unknown[1:]})" if len(unknown) > 1 else "") +
            f"; allowed keys are {sorted(_KEYS)}")
    spec = {"kind": "serial", "workers": 2, "address": None, "chunksize": 1, **executor}
    if spec["kind"] not in EXECUTOR_KINDS:
        raise ParamsError(f"executor.kind must be one of {list(EXECUTOR_KINDS)}; got "
                          f"{spec['kind']!r}")
    for key in ("workers", "chunksize"):
        v = spec[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ParamsError(f"executor.{key} must be a positive integer; got {v!r}")
    if spec["address"] is not None and not isinstance(spec["address"], str):
        raise ParamsError(f"executor.address must be a scheduler address string or null; got "
                          f"{spec['address']!r}")
    if spec["address"] is not None and spec["kind"] != "dask":
        raise ParamsError("executor.address is only used with executor.kind 'dask'")
    return spec


_NO_SETUP = object()
# the setup of this worker process, unpickled once by the pool's initializer
_WORKER: dict = {}


def _apply_chunk(func: Callable, chunk: list, setup=_NO_SETUP) -> list:
    """Apply ``func`` to each item of a chunk (runs on the worker)."""
    if setup is _NO_SETUP:
        return [func(item) for item in chunk]
    return [func(item, setup) for item in chunk]


def _init_worker(blob: bytes) -> None:
    """Pool initializer: unpickle the shipped setup once per worker process."""
    _WORKER["setup"] = pickle.loads(blob)


class _Boxed:
    """Holds a setup for ``Client.scatter``, which would otherwise scatter a dict's or a list's
    elements one by one (and rebuild the container in every task)."""

    def __init__(self, value):
        self.value = value


def _apply_chunk_boxed(func: Callable, chunk: list, box: _Boxed) -> list:
    return _apply_chunk(func, chunk, box.value)


def _apply_chunk_shipped(func: Callable, chunk: list) -> list:
    """Apply ``func(item, setup)`` with the setup this worker received at start-up."""
    return _apply_chunk(func, chunk, _WORKER["setup"])


def _progress(iterable, total, enabled, desc):
    if not enabled:
        return iterable
    from tqdm.auto import tqdm
    return tqdm(iterable, total=total, desc=desc)


def _check_picklable(func):
    try:
        pickle.dumps(func)
    except Exception as exc:  # noqa: BLE001 - any pickling failure means the same thing
        raise ParamsError(f"`func` {func!r} cannot be sent to worker processes ({exc}); pass a "
                          "top-level function (not a lambda or a local function), or use "
                          "executor.kind 'serial'") from None


def run_frames(func: Callable[..., Any], items: Iterable, *, executor: dict | None = None,
               progress: bool = False, setup: Any = _NO_SETUP) -> list:
    """Map ``func`` over ``items`` (frame indices or chunks), preserving order.

    Parameters
    ----------
    func : callable
        A picklable top-level function of one item; it must not rely on global state changed at
        run time (workers are fresh processes).
    items : iterable
        Frame indices, (start, stop) chunks, ... — materialised into a list.
    executor : dict or None
        Backend specification (see the module docstring); None runs serially in this process.
    progress : bool
        Show a tqdm progress bar (per item, or per chunk for the pools).
    setup : object, optional
        Shared read-only input of every call, built once by the caller: ``func`` is called as
        ``func(item, setup)``, and the setup is sent to each worker once (pool initializer,
        Dask scatter), not with every item. Workers must not modify it.

    Returns
    -------
    list
        ``[func(item) for item in items]`` (``func(item, setup)`` with a setup), in order.

    Raises
    ------
    ParamsError
        A bad executor specification (naming ``executor.<key>``) or an unpicklable ``func``
        for a parallel backend.
    """
    spec = executor_spec(executor)
    if not callable(func):
        raise ParamsError(f"`func` must be callable; got {type(func).__name__}")
    items = list(items)
    kind = spec["kind"]
    shipped = setup is not _NO_SETUP
    if kind == "serial" or not items:
        it = _progress(items, len(items), progress, "frames")
        return [func(i, setup) for i in it] if shipped else [func(i) for i in it]
    _check_picklable(func)
    blob = _pickled_setup(setup) if shipped else None
    cs = spec["chunksize"]
    chunks = [items[i:i + cs] for i in range(0, len(items), cs)]
    log.info("run_frames: %d items in %d chunks on %s x%d", len(items), len(chunks), kind,
             spec["workers"])
    if kind == "process":
        ctx = _pool_context()
        init = {} if blob is None else {"initializer": _init_worker, "initargs": (blob,)}
        task = _apply_chunk if blob is None else _apply_chunk_shipped
        with ProcessPoolExecutor(max_workers=min(spec["workers"], len(chunks)),
                                 mp_context=ctx, **init) as pool:
            futures = [pool.submit(task, func, ch) for ch in chunks]
            parts = [f.result() for f in _progress(futures, len(futures), progress, "chunks")]
    else:
        parts = _run_dask(func, chunks, spec, progress, setup)
    return [r for part in parts for r in part]


#: Modules the fork server imports once, so a worker forked from it starts with them loaded.
_PRELOAD = ["cavilib.stages.cavities", "cavilib.stages.bubbles", "cavilib.synth.bubbles",
            "cavilib.synth.fastcam"]


def _pool_context():
    """The start method of the process pool's workers.

    ``forkserver`` where the OS has it (Linux, macOS): a single-threaded server process, started
    once per parent process like a ``spawn`` worker (same interpreter, same environment, e.g.
    the pinned SIMD level), imports cavilib's stages once; every worker of every later pool is
    a fork of it, so a pool starts in milliseconds instead of each worker importing numpy,
    pandas, OpenCV and cavilib afresh (~3-5 s). ``spawn`` elsewhere. Both are safe with the
    parent's OpenCV/BLAS threads (the parent is never forked).
    """
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        return ctx
    return multiprocessing.get_context("spawn")


def _pickled_setup(setup) -> bytes:
    try:
        return pickle.dumps(setup, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # noqa: BLE001 - any pickling failure means the same thing
        raise ParamsError(f"the setup {type(setup).__name__} cannot be sent to worker processes "
                          f"({exc}); make it picklable, or use executor.kind 'serial'") from None


def _run_dask(func, chunks, spec, progress, setup=_NO_SETUP):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - dask is a declared dependency
        raise ParamsError("executor.kind 'dask' needs dask[distributed]; install it or use "
                          "'process'") from None
    cluster = None
    if spec["address"] is None:
        cluster = LocalCluster(n_workers=spec["workers"], threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(spec["address"])
    try:
        if setup is _NO_SETUP:
            futures = client.map(_apply_chunk, [func] * len(chunks), chunks, pure=False)
        else:                 # one copy per worker, referred to by every task
            shared = client.scatter(_Boxed(setup), broadcast=True, hash=False)
            futures = [client.submit(_apply_chunk_boxed, func, ch, shared, pure=False)
                       for ch in chunks]
        if progress:
            parts = [f.result() for f in _progress(futures, len(futures), True, "chunks")]
        else:
            parts = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return parts
