"""Notebook 05's nbval facts hold at seeds other than the one the notebook is built with.

A fact that flips with the seed would flip between machines too (a last-bit difference moves a
blob by a pixel, as a new seed does by more): issue 17. The thresholds in
``stages.bubbles.check_facts`` were set from the spread over seeds (``tools/fact_spread.py``);
this runs stage 05 on the ci twin (its full 600 fast frames) at two further seeds, with the
truth stand-in of stage 04's cavities, and asserts every boolean fact.
"""
from pathlib import Path

import pytest

from cavilib.io import write_table
from cavilib.params import load
from cavilib.stages import bubbles as stage
from cavilib.stages._common import context
from cavilib.synth.fastcam import stereo_cavities_standin

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("seed", [12, 13])
def test_notebook05_facts_hold_at_another_seed(tmp_path, seed):
    p = load(ROOT / "params" / "ci.yaml", seed=seed, condition__name=f"seed{seed}")
    ctx = context(p, str(tmp_path))
    write_table(ctx.data / "cavities.parquet", stereo_cavities_standin(p, twin_dir=ctx.twin))
    r = stage.run(ctx)
    facts = stage.check_facts(r)
    failed = {k: v for k, v in facts.items() if isinstance(v, bool) and not v}
    assert not failed, f"seed {seed}: {failed}; summary tracking {r.summary.get('tracking')}"
    assert sum(isinstance(v, bool) for v in facts.values()) >= 8   # the twin's facts are all there
