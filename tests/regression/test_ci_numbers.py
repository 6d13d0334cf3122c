"""Stored regression numbers: the key results of the ci runs must match tests/regression/ci_numbers.csv.

`make test` runs this after nbval has executed the notebooks at ci (runs/ci) and the chain has
run ci_B and ci_C (01-04), with CAVILIB_REGRESSION_RUNS pointing at that runs/ folder. Run on its
own (no such variable), it makes the three runs itself in a temporary folder (about 5 minutes).

A change that moves a number fails here with the old and new values; if the move is intended,
regenerate the table with ``python tools/regression_numbers.py --write`` and say why in the commit.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))

import regression_numbers as rn  # noqa: E402


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    given = os.environ.get("CAVILIB_REGRESSION_RUNS")
    if given:
        return Path(given)
    from cavilib.chain import run_chain
    out = tmp_path_factory.mktemp("runs")
    run_chain(ROOT / "params" / "ci.yaml", out=out, progress=None)
    for name in ("ci_B", "ci_C"):
        run_chain(ROOT / "params" / f"{name}.yaml", out=out, only="01-04", progress=None)
    return out


def test_table_covers_every_key():
    stored = {(r["run"], r["stage"], r["key"]) for r in rn.read_table()}
    wanted = {(run, stage, key) for run, stages in rn.KEYS.items()
              for stage, keys in stages.items() for key in keys}
    assert stored == wanted


def test_ci_numbers_as_stored(runs):
    diff = rn.differences(rn.read_table(), rn.collect(runs))
    assert not diff, ("ci results moved (regenerate with tools/regression_numbers.py --write "
                      "if intended):\n" + "\n".join(diff))


def test_differences_reports_a_moved_number():
    stored = [{"run": "ci", "stage": "04", "key": "n_cavities", "value": "2329"},
              {"run": "ci", "stage": "06", "key": "R0_fit_mm", "value": "0.3"}]
    moved = [{"run": "ci", "stage": "04", "key": "n_cavities", "value": "2330"},
             {"run": "ci", "stage": "06", "key": "R0_fit_mm", "value": "0.3000000001"}]
    diff = rn.differences(stored, moved)
    assert diff == ["ci/04/n_cavities: stored 2329, now 2330"]
