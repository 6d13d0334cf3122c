"""Tests of cavilib.executor: the three backends give identical, ordered results."""
import numpy as np
import pytest

from cavilib.errors import ParamsError
from cavilib.executor import executor_spec, run_frames


def frame_work(i):
    """Deterministic numpy work for frame ``i``: a seeded linear solve and a checksum."""
    rng = np.random.default_rng(1000 + int(i))
    a = rng.normal(size=(40, 40)) + 40 * np.eye(40)
    x = np.linalg.solve(a, rng.normal(size=40))
    return int(i), float(x.sum()), np.round(x[:3], 12)


def _expected(items):
    return [frame_work(i) for i in items]


def _same(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g[0] == w[0] and g[1] == w[1]
        np.testing.assert_array_equal(g[2], w[2])


ITEMS = [7, 3, 11, 0, 5, 9, 2]  # not sorted: order must be kept, not re-sorted


def test_serial_default():
    _same(run_frames(frame_work, ITEMS), _expected(ITEMS))
    _same(run_frames(frame_work, iter(ITEMS), executor={"kind": "serial"}), _expected(ITEMS))


def test_process_pool_matches_serial():
    got = run_frames(frame_work, ITEMS, executor={"kind": "process", "workers": 2,
                                                   "chunksize": 3})
    _same(got, _expected(ITEMS))


def test_dask_local_cluster_matches_serial():
    got = run_frames(frame_work, ITEMS, executor={"kind": "dask", "workers": 2, "chunksize": 2})
    _same(got, _expected(ITEMS))


def test_empty_items():
    assert run_frames(frame_work, [], executor={"kind": "process"}) == []


def test_bad_kind_names_the_key():
    with pytest.raises(ParamsError, match=r"executor\.kind"):
        run_frames(frame_work, ITEMS, executor={"kind": "threads"})


def test_bad_spec_values():
    with pytest.raises(ParamsError, match=r"executor\.workers"):
        executor_spec({"kind": "process", "workers": 0})
    with pytest.raises(ParamsError, match=r"executor\.chunksize"):
        executor_spec({"chunksize": 1.5})
    with pytest.raises(ParamsError, match=r"executor\.nworkers"):
        executor_spec({"nworkers": 2})
    with pytest.raises(ParamsError, match=r"executor\.address"):
        executor_spec({"kind": "process", "address": "tcp://127.0.0.1:8786"})
    assert executor_spec(None) == {"kind": "serial", "workers": 2, "address": None,
                                   "chunksize": 1}


def test_unpicklable_function_rejected_for_pools():
    with pytest.raises(ParamsError, match="top-level function"):
        run_frames(lambda i: i, ITEMS, executor={"kind": "process"})
    # serial accepts anything callable
    assert run_frames(lambda i: i * 2, [1, 2]) == [2, 4]


def work_with_setup(i, setup):
    """Frame work that reads a shared setup; reports which copy of the setup it saw."""
    import os
    return frame_work(i + setup["offset"]), os.getpid(), id(setup), float(setup["table"].sum())


SETUP = {"offset": 100, "table": np.arange(50_000, dtype=float)}


def _check_shipped(got, items):
    _same([g[0] for g in got], _expected([i + 100 for i in items]))
    assert all(g[3] == float(SETUP["table"].sum()) for g in got)
    # one copy of the setup per worker process: every task of a worker saw the same object,
    # i.e. it was unpickled once (in the initializer / by the scatter), not with every chunk
    copies = {}
    for _, pid, ident, _ in got:
        copies.setdefault(pid, set()).add(ident)
    assert all(len(ids) == 1 for ids in copies.values()), copies


def test_setup_serial_is_passed_unchanged():
    got = run_frames(work_with_setup, ITEMS, setup=SETUP)
    _check_shipped(got, ITEMS)
    assert {g[2] for g in got} == {id(SETUP)}   # the caller's object itself, no copy


def test_setup_shipped_once_per_process_worker():
    items = list(range(12))
    got = run_frames(work_with_setup, items, setup=SETUP,
                     executor={"kind": "process", "workers": 2, "chunksize": 1})
    _check_shipped(got, items)


def test_setup_scattered_once_per_dask_worker():
    items = list(range(8))
    got = run_frames(work_with_setup, items, setup=SETUP,
                     executor={"kind": "dask", "workers": 2, "chunksize": 1})
    _check_shipped(got, items)


def test_unpicklable_setup_rejected_for_pools():
    import threading
    with pytest.raises(ParamsError, match="setup"):
        run_frames(work_with_setup, ITEMS, setup={"offset": 0, "lock": threading.Lock()},
                   executor={"kind": "process"})


def test_stage05_detection_process_pool_equals_serial(tmp_path):
    """Stage 05 sends (start, stop) frame ranges and ships the frame source and the segmenter
    options once per worker: the detections are the serial ones, row for row."""
    import pandas as pd

    from cavilib.params import load
    from cavilib.stages import bubbles as stage
    from cavilib.stages._common import context
    p = load("params/ci.yaml", twin__refraction=False, twin__bubbles__n_frames=2,
             twin__bubbles__n_fast_frames=12)
    src = stage.fast_source(context(p, str(tmp_path / "r")))[0]
    serial = stage.detect_frames(src, p, chunk=3)
    pool = stage.detect_frames(src, p, chunk=3, executor={"kind": "process", "workers": 2})
    assert len(serial) > 0 and serial["frame"].nunique() > 6
    pd.testing.assert_frame_equal(pool, serial)
