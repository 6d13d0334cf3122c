"""IoU and speed of the default (U-Net) and classical segmenters on real front-lit cavitation.

Reads the validation frames of the shipped model (split in ``cavilib/models/cavitation_unet.json``)
from ``../shared/data/cavitation_labelled/`` and prints a table: IoU against the hand-made masks
(mean, min, quartiles) per method and the U-Net's CPU time and frames/s at 1280x704 on
one thread (with and without the flip test-time augmentation and a roi).

    python benchmarks/bench_unet.py [--methods unet classical] [--repeat 20]
    python benchmarks/bench_unet.py --methods unet --also old.onnx   # time another model too

Each timing is printed beside a reference OpenCV pipeline on the same frame in the same run
(Gaussian blur, Otsu threshold, connected components), so the ratio holds on a loaded machine.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from cavilib.segment import segment  # noqa: E402
from cavilib.unet import DEFAULT_MODEL, load_session, segment_unet  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "cavitation_labelled"


def iou(pred, truth):
    return float((pred & truth).sum() / max(1, (pred | truth).sum()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", nargs="+", default=["unet", "classical"])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--also", type=Path, nargs="*", default=[],
                    help="other ONNX models to time (and score) beside the shipped one")
    a = ap.parse_args(argv)
    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    frames = meta["validation"]["frames"]
    imgs = [cv2.imread(str(a.data / "img" / f"image_{n:04d}.png"), cv2.IMREAD_GRAYSCALE)
            for n in frames]
    masks = [cv2.imread(str(a.data / "mask" / f"image_{n:04d}.png"), cv2.IMREAD_GRAYSCALE) > 0
             for n in frames]
    print(f"{len(frames)} validation frames ({meta['validation']['rule']})")
    print(f"{'method':10s} {'mean':>6s} {'min':>6s} {'q25':>6s} {'median':>6s} {'q75':>6s}")
    for m in a.methods:
        v = np.array([iou(segment(im, method=m) > 0, t) for im, t in zip(imgs, masks)])
        print(f"{m:10s} {v.mean():6.3f} {v.min():6.3f} {np.quantile(v, .25):6.3f} "
              f"{np.median(v):6.3f} {np.quantile(v, .75):6.3f}")
        print(f"  per-frame histogram (edges 0, 0.5, 0.7, 0.8, 0.85, 0.9, 0.95, 1): "
              f"{np.histogram(v, [0, .5, .7, .8, .85, .9, .95, 1.0])[0].tolist()}")
    for path in a.also:
        v = np.array([iou(segment_unet(im, model=path), t) for im, t in zip(imgs, masks)])
        print(f"{path.name:10s} {v.mean():6.3f} {v.min():6.3f} {np.quantile(v, .25):6.3f} "
              f"{np.median(v):6.3f} {np.quantile(v, .75):6.3f}   ({path})")
    load_session(None)
    img = imgs[0]
    print(f"\nCPU time per {img.shape[1]}x{img.shape[0]} frame, one onnxruntime thread "
          f"(time.process_time, mean of {a.repeat}):")
    print(f"{'call':34s} {'ms':>7s} {'frames/s':>9s} {'x reference':>11s}")

    def reference():
        blur = cv2.GaussianBlur(img, (5, 5), 1.0)
        _, binary = cv2.threshold(blur, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        return cv2.connectedComponentsWithStats(binary, connectivity=8)

    extra = tuple((f"segment_unet(img, model={p.name})", lambda p=p: segment_unet(img, model=p))
                  for p in a.also)
    ref_dt = None
    for label, fn in (("reference OpenCV (blur+Otsu+CC)", reference),
                      ("segment_unet(img)", lambda: segment_unet(img)), *extra,
                      ("segment(img)  [default]", lambda: segment(img)),
                      ("segment(img, roi=...)", lambda: segment(img, roi=(64, 48, 760, 548))),
                      ("segment_unet(img, flips=True)", lambda: segment_unet(img, flips=True)),
                      ("segment(img, flips=True)", lambda: segment(img, flips=True))):
        fn()
        t0 = time.process_time()
        for _ in range(a.repeat):
            fn()
        dt = (time.process_time() - t0) / a.repeat
        ref_dt = ref_dt or dt
        print(f"{label:34s} {1e3 * dt:7.1f} {1 / dt:9.1f} {dt / ref_dt:11.1f}")

if __name__ == "__main__":
    main()
