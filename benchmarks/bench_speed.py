"""Speed at camera rate: classical segmentation (stage 04 and 05 settings) and the twin's
rendering, each measured side by side with a reference OpenCV pipeline on the same image in
the same run, so the ratio stays meaningful on a loaded machine.

Times are CPU seconds of this process (``time.process_time``) with OpenCV on one thread, i.e.
per core. Accuracy columns: the median per-bubble IoU against the generator's truth.

Rows
----
* ``segment 04``: front-lit bubbles at 1280x800 with a reference background (gain fitted),
  edges at half the local plateau of the PSF-deconvolved image (``psf_sigma_px`` 0.8) and the
  sub-pixel margin: the stage-04 settings. Reference pipeline: blur + absdiff against the
  reference + threshold + dilate + connected components.
* ``detect 05``: the same kind of frame at the fast camera's 640x400 with the stage-05 settings
  (running-median background, object edges) + ``regionprops_table``. Reference: blur +
  absdiff against a box-filtered background + threshold + connected components with stats.
* ``twin stereo pair`` / ``twin fast frame``: ``render_frame`` of the ci twin at 1280x800 /
  640x400 (supersample 2, no refraction). Reference: area downsampling of the supersampled
  image + blur + Gaussian noise (cv2.randn) + conversion to uint8, twice for a pair.

With ``--paper`` the twin rows use condition A's twin (supersample 3, refraction through the
bulged window, 600 stereo pairs / 6000 fast frames), the foil views cached under
``--twin-dir`` (built once, ~2 min; reused while TWIN_VERSION is unchanged).

Usage: python benchmarks/bench_speed.py [--repeat 10] [--no-twin] [--paper --twin-dir DIR]
"""
import argparse
import pathlib
import sys
import time

import cv2
import numpy as np
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from cavilib.segment import regionprops_table, segment  # noqa: E402
from test_segment import _background, frontlit, per_bubble_iou  # noqa: E402

cv2.setNumThreads(1)


def cpu(fn, repeat):
    fn()                                      # warm-up (caches, allocations)
    t = time.process_time()
    for _ in range(repeat):
        out = fn()
    return (time.process_time() - t) / repeat, out


def ref_segment(img, background):
    b = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.7)
    d = cv2.absdiff(b, background)
    _, t = cv2.threshold(d, 12.0, 1, cv2.THRESH_BINARY)
    t = cv2.dilate(t.astype(np.uint8), np.ones((3, 3), np.uint8))
    return cv2.connectedComponentsWithStats(t, connectivity=8, ltype=cv2.CV_32S)


def ref_detect(img):
    g = img.astype(np.float32)
    b = cv2.GaussianBlur(g, (0, 0), 0.7)
    bg = cv2.blur(g, (65, 65))
    _, t = cv2.threshold(cv2.absdiff(b, bg), 12.0, 1, cv2.THRESH_BINARY)
    return cv2.connectedComponentsWithStats(t.astype(np.uint8), connectivity=8,
                                            ltype=cv2.CV_32S)


def ref_render(shape, ss, rng):
    rad = np.full((shape[0] * ss, shape[1] * ss), 0.4, np.float32)

    def one():
        img = cv2.resize(rad, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
        img = cv2.GaussianBlur(img, (0, 0), 0.6)
        noise = np.empty(shape, np.float32)
        cv2.randn(noise, 0.0, 0.01)
        return np.clip((img + noise) * 255, 0, 255).astype(np.uint8)
    return one


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--no-twin", action="store_true")
    ap.add_argument("--paper", action="store_true", help="condition A's twin (ss 3, refraction)")
    ap.add_argument("--twin-dir", default=None, help="disk cache of the twin's foil views")
    args = ap.parse_args()
    rows = []

    shape = (800, 1280)
    img, truth = frontlit(shape=shape, n=100, seed=0)
    ref = cv2.GaussianBlur(_background(shape, 120.0).astype(np.float32), (0, 0), 0.8)
    kw = dict(method="classical", background=ref, edge_mode="local", psf_sigma_px=0.8, closing_px=2, min_area_px=6,
              return_margin=True)
    try:                                      # a video's reference is filtered once
        from cavilib.segment import prepare_reference
        kw["background"] = prepare_reference(ref, psf_sigma_px=0.8)
    except ImportError:
        pass
    dt, (lab, _) = cpu(lambda: segment(img, **kw), args.repeat)
    dr, _ = cpu(lambda: ref_segment(img, ref), args.repeat)
    rows.append({"step": "segment 04", "size": "1280x800", "ms": 1e3 * dt,
                 "per_s": 1 / dt, "opencv_ms": 1e3 * dr, "ratio": dt / dr,
                 "median_iou": np.median(per_bubble_iou(lab, truth))})

    fshape = (400, 640)
    fimg, ftruth = frontlit(shape=fshape, n=25, seed=1)

    def det():
        lab = segment(fimg, method="classical", closing_px=2, min_area_px=6)
        return lab, regionprops_table(lab, image=fimg)
    dt, (flab, _) = cpu(det, 3 * args.repeat)
    dr, _ = cpu(lambda: ref_detect(fimg), 3 * args.repeat)
    rows.append({"step": "detect 05", "size": "640x400", "ms": 1e3 * dt, "per_s": 1 / dt,
                 "opencv_ms": 1e3 * dr, "ratio": dt / dr,
                 "median_iou": np.median(per_bubble_iou(flab, ftruth))})

    if not args.no_twin:
        from cavilib.params import load
        from cavilib.synth.bubbles import fast_video, stereo_video
        if args.paper:
            p = load(ROOT / "params/condition_A.yaml")
        else:
            p = load(ROOT / "params/ci.yaml", twin__refraction=False, twin__bubbles__n_frames=40,
                     twin__image_size=[1280, 800], twin__fast_image_size=[640, 400],
                     twin__bubbles__n_fast_frames=400)
        ss = int(p.twin.supersample)
        v1, v2 = stereo_video(p, twin_dir=args.twin_dir)
        fv = fast_video(p, twin_dir=args.twin_dir)
        step = max(1, len(v1) // 7)
        ii = iter(range(1, 10 ** 6))

        def pair():
            i = (next(ii) * step) % len(v1)
            return v1.render(i), v2.render(i)
        dt, _ = cpu(pair, max(3, args.repeat // 2))
        one = ref_render((800, 1280), ss, None)
        dr, _ = cpu(lambda: (one(), one()), args.repeat)
        rows.append({"step": "twin stereo pair", "size": f"1280x800 ss{ss}", "ms": 1e3 * dt,
                     "per_s": 1 / dt, "opencv_ms": 1e3 * dr, "ratio": dt / dr,
                     "median_iou": np.nan})
        jj = iter(range(1, 10 ** 6))
        fstep = max(1, len(fv) // 11)
        dt, _ = cpu(lambda: fv.render((next(jj) * fstep) % len(fv)), args.repeat)
        one = ref_render((400, 640), ss, None)
        dr, _ = cpu(one, args.repeat)
        rows.append({"step": "twin fast frame", "size": f"640x400 ss{ss}", "ms": 1e3 * dt,
                     "per_s": 1 / dt, "opencv_ms": 1e3 * dr, "ratio": dt / dr,
                     "median_iou": np.nan})
    with pd.option_context("display.width", 160, "display.float_format", "{:.3f}".format):
        print(pd.DataFrame(rows).to_string(index=False))


if __name__ == "__main__":
    main()
