"""Benchmark: cavilib.segment (classical) and cavilib.sam (automatic mask generator).

Classical segmenter on synthetic front-lit and backlit frames (the generators of
tests/test_segment.py) at 640x400 and 1280x800, and the SAM generator with the tiny toy ONNX
models of tests/test_sam.py (so the SAM rows time the pipeline -- preprocessing, decoder calls,
postprocessing, stability, NMS -- not a real ViT encoder, which dominates with real weights).
Prints frames/s and the median / minimum per-bubble IoU against truth.

Usage: python benchmarks/bench_segment.py [--repeat 5]
"""
import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from cavilib.sam import generate_masks, load_sam  # noqa: E402
from cavilib.segment import segment  # noqa: E402
from test_sam import blob_frame, build_decoder, build_encoder  # noqa: E402
from test_segment import backlit, frontlit, per_bubble_iou  # noqa: E402


def timed(fn, repeat):
    fn()                                   # warm-up
    t = time.perf_counter()
    for _ in range(repeat):
        out = fn()
    return (time.perf_counter() - t) / repeat, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    rows = []
    for kind, gen in (("front-lit", frontlit), ("backlit", backlit)):
        for shape, n in (((400, 640), 25), ((800, 1280), 100)):
            img, truth = gen(shape=shape, n=n, seed=0)
            dt, lab = timed(lambda: segment(img, method="classical"), args.repeat)
            iou = per_bubble_iou(lab, truth)
            rows.append({"method": "classical", "frame": kind, "size": f"{shape[1]}x{shape[0]}",
                         "options": "default", "frames_per_s": 1 / dt, "ms_per_frame": 1e3 * dt,
                         "median_iou": np.median(iou), "min_iou": iou.min()})
        img, truth = gen(shape=(400, 640), n=25, seed=0)
        dt, lab = timed(lambda: segment(img, method="classical", split_touching=True),
                        args.repeat)
        iou = per_bubble_iou(lab, truth)
        rows.append({"method": "classical", "frame": kind, "size": "640x400",
                     "options": "split_touching", "frames_per_s": 1 / dt, "ms_per_frame": 1e3 * dt,
                     "median_iou": np.median(iou), "min_iou": iou.min()})
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        enc = build_encoder(d / "enc.onnx")
        decoders = {"1 prompt/call": build_decoder(d / "dec1.onnx"),
                    "batched": build_decoder(d / "decB.onnx", batch=None)}
        img, truth = blob_frame()
        for label, dec in decoders.items():
            model = load_sam(enc, dec)
            for pps in (16, 32):
                dt, (masks, _) = timed(lambda: generate_masks(img, model, points_per_side=pps),
                                       max(1, args.repeat // 2))
                best = [max(((m & t).sum() / (m | t).sum()) for m in masks) if len(masks) else 0
                        for t in truth]
                rows.append({"method": "sam (toy onnx)", "frame": "3 blobs",
                             "size": f"{img.shape[1]}x{img.shape[0]}",
                             "options": f"{label}, {pps}x{pps} points",
                             "frames_per_s": 1 / dt, "ms_per_frame": 1e3 * dt,
                             "median_iou": np.median(best), "min_iou": min(best)})
    with pd.option_context("display.width", 160, "display.float_format", "{:.3f}".format):
        print(pd.DataFrame(rows).to_string(index=False))


if __name__ == "__main__":
    main()
