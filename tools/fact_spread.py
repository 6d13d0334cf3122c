"""Spread of notebook 05's nbval facts over seeds, to set their thresholds with a margin.

    python tools/fact_spread.py [--seeds 11 12 13 14 15] [--out DIR]

Runs stage 05 on the ci twin (params/ci.yaml, its full 600 fast frames) at each seed, with the
truth stand-in for stage 04's cavities (as tests/test_stage_bubbles.py does), and prints, for
each quantity behind a fact of ``stages.bubbles.check_facts``, its value per seed, the worst
seed and the threshold the fact uses. A threshold is sound when the worst seed clears it by the
margin written beside it in ``check_facts``.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cavilib import simd  # noqa: E402

if simd.pinned_env() and any(os.environ.get(k) != v for k, v in simd.pinned_env().items()):
    # the pin must be in place before numpy loads: start again with it
    os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, **simd.pinned_env()})

import pandas as pd  # noqa: E402

from cavilib.io import write_table  # noqa: E402
from cavilib.params import load  # noqa: E402
from cavilib.stages import bubbles as stage  # noqa: E402
from cavilib.stages._common import context  # noqa: E402
from cavilib.synth.fastcam import stereo_cavities_standin  # noqa: E402


def quantities(summary: dict) -> dict:
    """The numbers behind notebook 05's facts."""
    t, ts, sf = summary["tracking"], summary.get("tracking_single") or {}, summary["scale_fit"]
    return {"n_single_bubbles": summary["n_single_bubbles"],
            "scale_scatter_pct": sf["scatter_pct"],
            "completeness_isolated": t["completeness"],
            "completeness_single": ts.get("completeness"),
            "id_switch_pct_isolated": t["id_switch_pct"],
            "id_switch_pct_single": ts.get("id_switch_pct"),
            "scale_truth_error_pct": sf["truth_median_error_pct"],
            "feature_error_median_pct": summary["feature_error_median_pct"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14, 15])
    ap.add_argument("--params", default=str(ROOT / "params" / "ci.yaml"))
    ap.add_argument("--out", default=None, help="runs folder (default: a temporary one)")
    a = ap.parse_args(argv)
    out = Path(a.out or tempfile.mkdtemp(prefix="fact-spread-"))
    rows = {}
    for seed in a.seeds:
        p = load(a.params, seed=seed, condition__name=f"spread{seed}")
        ctx = context(p, str(out))
        write_table(ctx.data / "cavities.parquet", stereo_cavities_standin(p, twin_dir=ctx.twin))
        r = stage.run(ctx)
        rows[seed] = quantities(r.summary) | {f"fact:{k}": v for k, v in stage.check_facts(r).items()
                                              if isinstance(v, bool)}
        print(f"seed {seed}: {rows[seed]}", flush=True)
    table = pd.DataFrame(rows)
    pd.set_option("display.width", 200)
    print(table.to_string())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
