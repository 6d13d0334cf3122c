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
