"""Benchmark: the analysis at camera speed -- classical segmentation, fast-frame detection and
the stage-04 stereo pair, each measured side by side with a reference OpenCV pipeline.

Rows (CPU time of this process, ``time.process_time``, OpenCV on one thread: per core):

* ``segment 04``: front-lit bubbles at 1280x800 (the generator of tests/test_segment.py) with
  a prepared reference background (gain fitted), edges at half the local plateau of the
  PSF-deconvolved image (``psf_sigma_px`` 0.8) and the sub-pixel margin: stage 04's settings.
  Reference pipeline: blur + absdiff against the reference + threshold + dilate +
  ``connectedComponentsWithStats``.
* ``detect 05``: front-lit bubbles at the fast camera's 640x400 with stage 05's settings
  (running-median background, object edges) + ``regionprops_table``. Reference: blur + absdiff
  against a box-filtered background + threshold + ``connectedComponentsWithStats``.
* ``backlit``: dark bubbles at 1280x800, default options (the real-footage shadowgraphy path).
* ``stage 04 pair``: one stereo pair of the refraction-free ci twin (``--pair-size``, default
  the ci's 640x400): undistort + dewarp both views, segment them in the roi with their
  references, then :func:`cavilib.cavities.measure_frame` (filter, matching, rescue, sub-pixel
  silhouette areas). Reference: for each view, a remap + the ``segment 04`` reference pipeline.

``ratio`` is the row's time over the reference pipeline's, measured in the same process, so it
stays meaningful on a loaded machine. ``median_iou`` is the median per-bubble IoU against the
generator's truth (stage 04 pair: the mean of both views' segmentation IoU against the twin's
truth labels).

With ``--baseline REV`` the same rows are also timed for the cavilib of git revision ``REV``
(``git archive`` into a temporary folder, run in a subprocess on the same inputs), alternating
with the working tree's cavilib, and the table shows both and the speed-up (same machine, same
run). ``--sam`` adds the SAM pipeline rows (tiny toy ONNX models of tests/test_sam.py).

Usage: python benchmarks/bench_segment.py [--repeat 10] [--baseline 68f9267] [--no-pair] [--sam]
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]


def cpu(fn, repeat):
    fn()                                      # warm-up (caches, allocations)
    t = time.process_time()
    for _ in range(repeat):
        out = fn()
    return (time.process_time() - t) / repeat, out


def measure(repeat: int, pair: bool, pair_size) -> list:
    """The rows for the cavilib first on ``sys.path`` (a list of dicts)."""
    import cv2
    from cavilib.segment import prepare_reference, regionprops_table, segment
    from test_segment import _background, backlit, frontlit, per_bubble_iou
    cv2.setNumThreads(1)

    def ref_segment(img, background):
        b = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.7)
        _, t = cv2.threshold(cv2.absdiff(b, background), 12.0, 1, cv2.THRESH_BINARY)
        t = cv2.dilate(t.astype(np.uint8), np.ones((3, 3), np.uint8))
        return cv2.connectedComponentsWithStats(t, connectivity=8, ltype=cv2.CV_32S)

    def ref_detect(img):
        g = img.astype(np.float32)
        b = cv2.GaussianBlur(g, (0, 0), 0.7)
        _, t = cv2.threshold(cv2.absdiff(b, cv2.blur(g, (65, 65))), 12.0, 1, cv2.THRESH_BINARY)
        return cv2.connectedComponentsWithStats(t.astype(np.uint8), connectivity=8,
                                                ltype=cv2.CV_32S)

    rows = []

    def row(step, size, dt, dr, iou):
        rows.append({"step": step, "size": size, "ms": 1e3 * dt, "per_s": 1 / dt,
                     "opencv_ms": 1e3 * dr, "ratio": dt / dr, "median_iou": iou})

    shape = (800, 1280)
    img, truth = frontlit(shape=shape, n=100, seed=0)
    ref = cv2.GaussianBlur(_background(shape, 120.0).astype(np.float32), (0, 0), 0.8)
    kw = dict(method="classical", background=prepare_reference(ref, psf_sigma_px=0.8),
              edge_mode="local", psf_sigma_px=0.8, closing_px=2, min_area_px=6,
              return_margin=True)
    dt, (lab, _) = cpu(lambda: segment(img, **kw), repeat)
    dr, _ = cpu(lambda: ref_segment(img, ref), repeat)
    row("segment 04", "1280x800", dt, dr, float(np.median(per_bubble_iou(lab, truth))))

    fimg, ftruth = frontlit(shape=(400, 640), n=25, seed=1)

    def det():
        lab = segment(fimg, method="classical", closing_px=2, min_area_px=6)
        return lab, regionprops_table(lab, image=fimg)
    dt, (flab, _) = cpu(det, 3 * repeat)
    dr, _ = cpu(lambda: ref_detect(fimg), 3 * repeat)
    row("detect 05", "640x400", dt, dr, float(np.median(per_bubble_iou(flab, ftruth))))

    bimg, btruth = backlit(shape=shape, n=100, seed=0)
    dt, blab = cpu(lambda: segment(bimg, method="classical"), repeat)
    dr, _ = cpu(lambda: ref_detect(bimg), repeat)
    row("backlit", "1280x800", dt, dr, float(np.median(per_bubble_iou(blab, btruth))))

    if pair:
        rows.append(stage04_pair(repeat, pair_size, ref_segment))
    return rows


def stage04_pair(repeat, size, ref_segment) -> dict:
    """Per stereo pair of stage 04 on the refraction-free ci twin (see the module doc)."""
    import cv2
    import bench_cavities as bc
    from cavilib.cavities import measure_frame
    from cavilib.dewarp import dewarp_image
    from cavilib.params import load
    from cavilib.stages import cavities as S
    from cavilib.stages._common import context
    n = 6
    fast = [int(size[0]) // 2, int(size[1]) // 2]
    p = load(ROOT / "params/ci.yaml", twin__refraction=False, twin__bubbles__n_frames=n,
             twin__image_size=list(size), twin__fast_image_size=fast)
    cal, dw, g = bc.inputs(p)
    with tempfile.TemporaryDirectory() as d:
        job = S.make_job(context(p, d), calibration=cal, dewarp=dw, surface=g)
        st = S.frame_setup(job)
        frames = [[st.src[k].render(i) for k in range(2)] for i in range(n)]
    maps = st.geometry.maps
    it = iter(range(10 ** 6))
    ious = []

    def one():
        i = next(it) % n
        imgs = [dewarp_image(frames[i][k][0], maps[k]) for k in range(2)]
        segs = [S.segment_view(im, st, k) for k, im in enumerate(imgs)]
        return i, segs, measure_frame([s[0] for s in segs], [s[1] for s in segs],
                                      [s[2] for s in segs], geometry=st.geometry,
                                      surface=job.surface, options=st.options,
                                      seeds=([p.seed, i, 0], [p.seed, i, 1]), frame=i)
    dt, _ = cpu(one, max(n, repeat))
    for i in range(n):                          # segmentation IoU against the twin's truth
        imgs = [dewarp_image(frames[i][k][0], maps[k]) for k in range(2)]
        for k in range(2):
            lab = S.segment_view(imgs[k], st, k)[0] > 0
            tru = cv2.remap(frames[i][k][1], maps[k].map_x, maps[k].map_y, cv2.INTER_NEAREST,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
            if tru.any():
                ious.append((lab & tru).sum() / (lab | tru).sum())
    refs = [np.asarray(r.image if hasattr(r, "image") else r, np.float32) for r in st.reference]

    def opencv_pair():
        for k in range(2):
            im = cv2.remap(frames[0][k][0], maps[k].map_x, maps[k].map_y, cv2.INTER_LINEAR)
            ref_segment(im, refs[k])
    dr, _ = cpu(opencv_pair, max(n, repeat))
    return {"step": "stage 04 pair", "size": f"2x{size[0]}x{size[1]}", "ms": 1e3 * dt,
            "per_s": 1 / dt, "opencv_ms": 1e3 * dr, "ratio": dt / dr,
            "median_iou": float(np.mean(ious)) if ious else np.nan}


def run_child(cavilib_root, args) -> list:
    """The rows measured in a subprocess importing cavilib from ``cavilib_root``."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(cavilib_root), str(ROOT / "tests"), str(ROOT / "benchmarks")]))
    cmd = [sys.executable, __file__, "--child", "--repeat", str(args.repeat),
           "--pair-size", *map(str, args.pair_size)] + (["--no-pair"] if args.no_pair else [])
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def sam_rows(repeat) -> list:
    from cavilib.sam import generate_masks, load_sam
    from test_sam import blob_frame, build_decoder, build_encoder
    rows = []
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        enc = build_encoder(d / "enc.onnx")
        decoders = {"1 prompt/call": build_decoder(d / "dec1.onnx"),
                    "batched": build_decoder(d / "decB.onnx", batch=None)}
        img, truth = blob_frame()
        for label, dec in decoders.items():
            model = load_sam(enc, dec)
            for pps in (16, 32):
                dt, (masks, _) = cpu(lambda: generate_masks(img, model, points_per_side=pps),
                                     max(1, repeat // 2))
                best = [max(((m & t).sum() / (m | t).sum()) for m in masks) if len(masks) else 0
                        for t in truth]
                rows.append({"step": f"sam (toy onnx) {label}, {pps}x{pps} points",
                             "size": f"{img.shape[1]}x{img.shape[0]}", "ms": 1e3 * dt,
                             "per_s": 1 / dt, "median_iou": np.median(best)})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--baseline", default=None, help="git revision to compare with")
    ap.add_argument("--no-pair", action="store_true", help="skip the stage-04 pair row")
    ap.add_argument("--pair-size", type=int, nargs=2, default=[640, 400],
                    help="stereo image size of the pair row [px]")
    ap.add_argument("--sam", action="store_true", help="also the SAM pipeline rows")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:              # a subprocess of --baseline: rows as JSON on the last line
        print(json.dumps(measure(args.repeat, not args.no_pair, args.pair_size)))
        return
    fmt = {"display.width": 200, "display.float_format": "{:.3f}".format}
    if args.baseline is None:
        sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "benchmarks")]
        table = pd.DataFrame(measure(args.repeat, not args.no_pair, args.pair_size))
    else:
        with tempfile.TemporaryDirectory() as d:
            arch = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline, "cavilib"],
                                  check=True, capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", d], input=arch, check=True)
            runs = {"before": [], "after": []}
            for _ in range(2):                 # alternating, the faster of two runs each
                runs["before"].append(run_child(d, args))
                runs["after"].append(run_child(ROOT, args))
        best = {k: pd.DataFrame([min(r, key=lambda x: x["ms"]) for r in zip(*v)])
                for k, v in runs.items()}
        b, a = best["before"], best["after"]
        table = pd.DataFrame({
            "step": a["step"], "size": a["size"],
            "before_ms": b["ms"], "after_ms": a["ms"], "after_per_s": a["per_s"],
            "speed_up": b["ms"] / a["ms"], "opencv_ms": a["opencv_ms"],
            "before_ratio": b["ratio"], "after_ratio": a["ratio"],
            "before_iou": b["median_iou"], "after_iou": a["median_iou"]})
        print(f"before = {args.baseline}, after = the working tree; load average "
              f"{os.getloadavg()[0]:.1f}")
    with pd.option_context(*[x for kv in fmt.items() for x in kv]):
        print(table.to_string(index=False))
        if args.sam:
            if args.baseline is not None:
                sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
            print(pd.DataFrame(sam_rows(args.repeat)).to_string(index=False))


if __name__ == "__main__":
    main()
