"""Train the compact U-Net shipped as cavilib/models/cavitation_unet.onnx (dev-time tool).

Needs PyTorch (a development-only dependency, not a runtime one: ``pip install torch``) and the
labelled real frames of ``../shared/data/cavitation_labelled/`` (350 pairs, MIT licence,
(c) 2024 Grigorios Hatzissawidis). Run from the repository root::

    python tools/train_cavitation_unet.py                 # the whole RECIPE, runs A ... I
    python tools/train_cavitation_unet.py --stage I       # only I, from runs/unet_train/G
    python tools/train_cavitation_unet.py --stage H       # the earlier shipped run (EARLIER)
    python tools/train_cavitation_unet.py --epochs 10 --init x/ckpt.pt --out runs/try  # custom

The shipped model is the last run (``SHIPPED``, I) of ``RECIPE``: a chain of runs at growing input size, each
fine-tuning the previous run's last weights. Each run writes ``<out>/<run>/ckpt.pt`` (every
epoch), ``log.csv`` (loss and validation IoU every ``--eval-every`` epochs, watched, not used to
pick an epoch), ``val_iou.csv`` (final per-frame validation IoU at full resolution, through
cavilib's own pre-processing), ``cavitation_unet.onnx`` and ``cavitation_unet.json`` (the
validation through ``cavilib.unet.segment_unet``); copy the last two to ``cavilib/models/`` and
the numbers to ``docs/model_card_cavitation_unet.md``.

Validation split: seven contiguous blocks of ten frame numbers, 41-50, 91-100, ..., 341-350
(70 frames, spread over the campaign); the frame next to each block on either side is dropped
from training (neighbouring frames are correlated), leaving 267 training frames.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from cavilib.unet import MODEL_SHAPE, _CLIP, _HI_PCT, _LO_PCT, preprocess  # noqa: E402

SHAPE = MODEL_SHAPE  # (cols, rows) of the network input; --size overrides

DATA = ROOT.parent / "shared" / "data" / "cavitation_labelled"
SEED = 13


def split(n_frames: int = 350):
    """Frame numbers (1-based) of the validation and training sets."""
    nums = np.arange(1, n_frames + 1)
    val = nums[((nums - 1) // 10) % 5 == 4]
    guard = set((val - 1).tolist()) | set((val + 1).tolist())
    train = np.array([n for n in nums if n not in set(val.tolist()) and n not in guard])
    return val, train


def load(nums, data=DATA):
    """Full-resolution frames, masks and their model-scale versions."""
    imgs, masks, small_i, small_m = [], [], [], []
    for n in nums:
        im = cv2.imread(str(data / "img" / f"image_{n:04d}.png"), cv2.IMREAD_GRAYSCALE)
        m = cv2.imread(str(data / "mask" / f"image_{n:04d}.png"), cv2.IMREAD_GRAYSCALE)
        if im is None or m is None:
            raise SystemExit(f"cannot read frame {n} under {data}")
        imgs.append(im)
        masks.append(m > 0)
        small_i.append(cv2.resize(im.astype(np.float32), SHAPE, interpolation=cv2.INTER_AREA))
        small_m.append(cv2.resize((m > 0).astype(np.float32), SHAPE,
                                  interpolation=cv2.INTER_AREA))
    return imgs, masks, np.stack(small_i), np.stack(small_m)


# ----------------------------------------------------------------------------------------------
# network
# ----------------------------------------------------------------------------------------------
def block(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class UNet(nn.Module):
    """U-Net, channels ``widths`` per level, max-pool down, bilinear up + 1x1 conv, logit out."""

    def __init__(self, widths=(8, 16, 32, 64, 128)):
        super().__init__()
        self.enc = nn.ModuleList()
        cin = 1
        for w in widths:
            self.enc.append(block(cin, w))
            cin = w
        self.up = nn.ModuleList()
        self.dec = nn.ModuleList()
        for w_hi, w_lo in zip(widths[-2::-1], widths[:0:-1]):
            self.up.append(nn.Conv2d(w_lo, w_hi, 1))
            self.dec.append(block(2 * w_hi, w_hi))
        self.head = nn.Conv2d(widths[0], 1, 1)

    def forward(self, x):
        skips = []
        for i, e in enumerate(self.enc):
            x = e(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        x = skips.pop()
        for up, dec in zip(self.up, self.dec):
            s = skips.pop()
            x = up(F.interpolate(x, size=s.shape[-2:], mode="bilinear", align_corners=False))
            x = dec(torch.cat([x, s], dim=1))
        return self.head(x)


# ----------------------------------------------------------------------------------------------
# augmentation (on model-scale tensors, vectorised over the batch)
# ----------------------------------------------------------------------------------------------
def normalise_t(x):
    """Torch twin of cavilib.unet.normalise (same percentiles, linear interpolation)."""
    flat = x.flatten(1)
    lo = torch.quantile(flat, _LO_PCT / 100, dim=1).view(-1, 1, 1, 1)
    hi = torch.quantile(flat, _HI_PCT / 100, dim=1).view(-1, 1, 1, 1)
    span = torch.maximum(hi - lo, 1e-6 * torch.clamp(hi.abs(), min=1.0))
    return torch.clamp((x - lo) / span, *_CLIP)


#: augmentation ranges: "strong" (runs A-G), "mild" (the last fine-tuning runs, H and I); same draws
AUG = {
    "strong": dict(scale=1.15, rot=4.0, shift=0.06, gamma=1.7, con=(0.6, 0.8), off=(-0.05, 0.25),
                   ramp=(0.3, 0.2), blur=0.25, noise=0.04),
    "mild": dict(scale=1.10, rot=3.0, shift=0.05, gamma=1.3, con=(0.8, 0.4), off=(-0.03, 0.13),
                 ramp=(0.15, 0.1), blur=0.15, noise=0.02),
}


def augment(img, msk, g, strength="strong"):
    """img: (B,1,H,W) counts/255, msk: (B,1,H,W) soft mask; g: torch.Generator."""
    A = AUG[strength]
    b, _, h, w = img.shape
    u = lambda *s: torch.rand(*s, generator=g)  # noqa: E731
    # geometry: flips, scale 1/s..s, shift, rotation (aspect-correct)
    sx = torch.where(u(b) < 0.5, -1.0, 1.0)
    sy = torch.where(u(b) < 0.5, -1.0, 1.0)
    sc = torch.exp((u(b) * 2 - 1) * math.log(A["scale"]))
    th = (u(b) * 2 - 1) * math.radians(A["rot"])
    tx, ty = (u(b) * 2 - 1) * A["shift"] * 2, (u(b) * 2 - 1) * A["shift"] * 2
    ar = w / h
    cos, sin = torch.cos(th) / sc, torch.sin(th) / sc
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0] = cos * sx
    theta[:, 0, 1] = -sin / ar * sy
    theta[:, 1, 0] = sin * ar * sx
    theta[:, 1, 1] = cos * sy
    theta[:, 0, 2], theta[:, 1, 2] = tx, ty
    grid = F.affine_grid(theta, img.shape, align_corners=False)
    img = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    msk = F.grid_sample(msk, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    # photometry: gamma, contrast, black level, illumination ramp, blur, noise
    gam = torch.exp((u(b) * 2 - 1) * math.log(A["gamma"])).view(-1, 1, 1, 1)
    img = img.clamp(0, 1) ** gam
    con = (A["con"][0] + A["con"][1] * u(b)).view(-1, 1, 1, 1)
    off = (A["off"][0] + A["off"][1] * u(b)).view(-1, 1, 1, 1)
    xs = torch.linspace(-1, 1, w).view(1, 1, 1, w)
    ys = torch.linspace(-1, 1, h).view(1, 1, h, 1)
    ramp = (1 + (u(b) * 2 - 1).view(-1, 1, 1, 1) * A["ramp"][0] * xs
            + (u(b) * 2 - 1).view(-1, 1, 1, 1) * A["ramp"][1] * ys)
    img = img * con * ramp + off
    blur = u(b) < A["blur"]
    if blur.any():
        k = torch.tensor([1.0, 2.0, 1.0]) / 4
        k2 = (k[:, None] * k[None, :]).view(1, 1, 3, 3)
        img = torch.where(blur.view(-1, 1, 1, 1), F.conv2d(img, k2, padding=1), img)
    sig = (u(b) * A["noise"]).view(-1, 1, 1, 1)
    img = img + sig * torch.randn(img.shape, generator=g)
    return normalise_t(img), msk


def loss_fn(logit, target):
    bce = F.binary_cross_entropy_with_logits(logit, target)
    p = torch.sigmoid(logit)
    inter = (p * target).sum(dim=(1, 2, 3))
    dice = 1 - (2 * inter + 1) / (p.sum(dim=(1, 2, 3)) + target.sum(dim=(1, 2, 3)) + 1)
    return bce + dice.mean()


@torch.no_grad()
def evaluate(net, imgs, masks):
    """Per-frame IoU at full resolution, through cavilib.unet.preprocess."""
    net.eval()
    x = torch.from_numpy(np.concatenate([preprocess(im, shape=SHAPE) for im in imgs]))
    logits = torch.cat([net(x[i:i + 10]) for i in range(0, len(x), 10)]).numpy()[:, 0]
    ious = []
    for lg, m in zip(logits, masks):
        pred = cv2.resize(lg, (m.shape[1], m.shape[0]), interpolation=cv2.INTER_LINEAR) > 0
        ious.append((pred & m).sum() / max(1, (pred | m).sum()))
    net.train()
    return np.array(ious)


def finalize(out: Path, data: Path = DATA, args=None):
    """Evaluate ``<out>/cavitation_unet.onnx`` through cavilib (onnxruntime, one thread) on the
    validation frames and write ``<out>/cavitation_unet.json`` (split, per-frame IoU, floors)."""
    import json
    import onnxruntime
    from cavilib import unet
    val_n, train_n = split()
    imgs, masks, _, _ = load(val_n, data)
    model = out / "cavitation_unet.onnx"

    def val_iou(flips):
        return np.array([(p & m).sum() / max(1, (p | m).sum())
                         for p, m in ((unet.segment_unet(im, model=model, flips=flips), m)
                                      for im, m in zip(imgs, masks))])

    ious = val_iou(False)        # cavilib's default (no test-time flips)
    ious_flips = val_iou(True)
    sub = sorted(set(val_n[::10].tolist()) | set(val_n[9::10].tolist()))
    sub_iou = ious[np.isin(val_n, sub)]
    # IoU by how much of the frame is vapour: small cavities are where a fixed boundary error
    # costs the most IoU, so a mean alone hides them
    share = np.array([m.mean() for m in masks])
    by_size = {}
    for name, lo, hi in SIZE_CLASSES:
        sel = (share >= lo) & (share < hi)
        by_size[name] = {"vapour_share": [lo, hi if hi < 1 else 1.0], "frames": int(sel.sum()),
                         "mean": round(float(ious[sel].mean()), 4) if sel.any() else None,
                         "min": round(float(ious[sel].min()), 4) if sel.any() else None}
    meta = {
        "model": "cavitation_unet.onnx", "input": {"cols": SHAPE[0], "rows": SHAPE[1]},
        "widths": list(args.widths) if args else None, "seed": SEED,
        "onnxruntime": onnxruntime.__version__, "torch": torch.__version__,
        "flips": "validation without test-time flips (cavilib.unet default flips=False); "
                 "flips=True (mean logit of the 4 flipped copies) in validation.flips",
        "training": {"init": str(args.init) if args and args.init else None,
                     "frames": len(train_n), "epochs": args.epochs if args else None,
                     "batch": args.batch if args else None, "lr": args.lr if args else None,
                     "aug": {"name": args.aug, **AUG[args.aug]} if args and args.aug else None,
                     "recipe": RECIPE},
        "data": "../shared/data/cavitation_labelled (MIT licence, (c) 2024 Grigorios Hatzissawidis)",
        "validation": {
            "rule": "frame numbers 41-50, 91-100, ..., 341-350 (blocks of 10, one every 50); "
                    "the frame either side of a block is not trained on",
            "frames": val_n.tolist(), "iou": [round(float(v), 5) for v in ious],
            "mean": round(float(ious.mean()), 4), "min": round(float(ious.min()), 4),
            "median": round(float(np.median(ious)), 4),
            "flips": {"mean": round(float(ious_flips.mean()), 4),
                      "min": round(float(ious_flips.min()), 4),
                      "median": round(float(np.median(ious_flips)), 4)},
            "histogram_edges": [0, 0.5, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0],
            "histogram": np.histogram(ious, [0, .5, .7, .8, .85, .9, .95, 1.0])[0].tolist(),
            "quartiles": [round(float(q), 4) for q in np.percentile(ious, [25, 50, 75])],
            "by_vapour_share": by_size,
            # test floors on the 14-frame subset (first + last frame of each block): the mean,
            # the lower quartile (what a typical poor frame reaches) and the worst frame
            "floor": {"mean": float(np.floor((sub_iou.mean() - 0.03) * 100) / 100),
                      "q25": float(np.floor((np.percentile(sub_iou, 25) - 0.03) * 100) / 100),
                      "min": float(np.floor((sub_iou.min() - 0.05) * 100) / 100)},
        },
    }
    (out / "cavitation_unet.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


#: size classes of the validation report: share of the frame's pixels that are vapour
SIZE_CLASSES = (("small", 0.0, 0.05), ("medium", 0.05, 0.2), ("large", 0.2, 1.01))

#: the runs that made the shipped model, in order; each starts from the previous run's last
#: weights (a new optimiser and one-cycle schedule each time). SHIPPED names the shipped one.
RECIPE = {
    "A": dict(init=None, epochs=28, lr=3e-3, size=(160, 88), aug="strong"),
    "B": dict(init="A", epochs=16, lr=1e-3, size=(160, 88), aug="strong"),
    "E": dict(init="B", epochs=18, lr=1e-3, size=(256, 144), aug="strong"),
    "F": dict(init="E", epochs=16, lr=5e-4, size=(256, 144), aug="strong"),
    "G": dict(init="F", epochs=14, lr=3e-4, size=(256, 144), aug="strong"),
    "I": dict(init="G", epochs=16, lr=1e-3, size=(512, 288), aug="mild"),
}
#: the run whose export is cavilib/models/cavitation_unet.onnx
SHIPPED = "I"
#: earlier shipped runs, kept so their numbers in the model card can be re-made (``--stage H``
#: after G); not part of the chain to the shipped model
EARLIER = {"H": dict(init="G", epochs=10, lr=1e-3, size=(384, 208), aug="mild")}
WIDTHS = (8, 16, 32, 64, 128)


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog="Without options: the whole RECIPE (A, B, E, F, G, I) under --out/<run>; the "
               "last run's cavitation_unet.onnx/.json are the shipped ones. With --stage X: only "
               "run X (from --out/<previous>/ckpt.pt). Any of --epochs/--lr/--size/--aug/--init/"
               "--widths makes it one custom run in --out (defaults: run H's settings).")
    ap.add_argument("--stage", choices=["all", *RECIPE, *EARLIER], default=None)
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--size", type=int, nargs=2, default=None, metavar=("COLS", "ROWS"))
    ap.add_argument("--widths", type=int, nargs="+", default=None)
    ap.add_argument("--eval-every", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("runs/unet_train"))
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--aug", choices=sorted(AUG), default=None,
                    help="augmentation ranges (see AUG)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init", type=Path, default=None,
                    help="start from the weights of this checkpoint (a new schedule: fine-tuning)")
    ap.add_argument("--finalize", action="store_true",
                    help="only evaluate <out>/cavitation_unet.onnx and write its .json")
    a = ap.parse_args(argv)
    custom = any(v is not None for v in (a.epochs, a.lr, a.size, a.aug, a.init, a.widths))
    if a.finalize or custom:
        if a.stage not in (None, "all") and custom and not a.finalize:
            ap.error("--stage and custom run options exclude each other")
        stage = a.stage if a.stage not in (None, "all") else SHIPPED
        base = {**RECIPE, **EARLIER}[stage]
        for k in ("epochs", "lr", "size", "aug"):
            if getattr(a, k) is None:
                setattr(a, k, base[k])
        if a.finalize and a.init is None and base["init"] is not None and not custom:
            a.init = Path("runs/unet_train") / base["init"] / "ckpt.pt"  # the recipe's path; recorded only
        a.widths = list(a.widths or WIDTHS)
        train(a)
        return
    out = a.out
    for name in (RECIPE if a.stage in (None, "all") else [a.stage]):
        r = {**RECIPE, **EARLIER}[name]
        a.epochs, a.lr, a.size, a.aug = r["epochs"], r["lr"], r["size"], r["aug"]
        a.widths, a.out = list(WIDTHS), out / name
        a.init = None if r["init"] is None else out / r["init"] / "ckpt.pt"
        train(a)


def train(a):
    """One run (or, with ``a.finalize``, only the evaluation of its exported model)."""
    global SHAPE
    SHAPE = tuple(a.size)
    if a.finalize:
        finalize(a.out, a.data, a)
        return
    torch.set_num_threads(a.threads)
    torch.manual_seed(SEED)
    np.random.seed(SEED)
    torch.use_deterministic_algorithms(True)
    a.out.mkdir(parents=True, exist_ok=True)

    val_n, train_n = split()
    _, _, tr_i, tr_m = load(train_n, a.data)
    va_imgs, va_masks, _, _ = load(val_n, a.data)
    tr_i = torch.from_numpy(tr_i / 255.0).float()[:, None]
    tr_m = torch.from_numpy(tr_m).float()[:, None]

    net = UNet(tuple(a.widths))
    n_par = sum(p.numel() for p in net.parameters())
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)
    steps_per_epoch = math.ceil(len(tr_i) / a.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, epochs=a.epochs,
                                                steps_per_epoch=steps_per_epoch, pct_start=0.1)
    g = torch.Generator().manual_seed(SEED)
    start = 0
    if a.init is not None:
        net.load_state_dict(torch.load(a.init, weights_only=False)["net"])
    ck = a.out / "ckpt.pt"
    if a.resume and ck.exists():
        st = torch.load(ck, weights_only=False)
        net.load_state_dict(st["net"]), opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"]), g.set_state(st["gen"])
        start = st["epoch"] + 1
    logf = open(a.out / "log.csv", "a")
    if start == 0:
        logf.write(f"# init={a.init} size={SHAPE} widths={a.widths} threads={a.threads} epochs={a.epochs} "
                   f"batch={a.batch} lr={a.lr} aug={a.aug} params={n_par} train={len(train_n)} "
                   f"val={len(val_n)} seed={SEED}\n")
        logf.write("epoch,loss,val_iou_mean,val_iou_min,seconds\n")
        logf.flush()
    t0 = time.time()
    for ep in range(start, a.epochs):
        perm = torch.randperm(len(tr_i), generator=g)
        tot = 0.0
        for k in range(steps_per_epoch):
            idx = perm[k * a.batch:(k + 1) * a.batch]
            x, y = augment(tr_i[idx], tr_m[idx], g, a.aug)
            loss = loss_fn(net(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tot += float(loss.detach()) * len(idx)
        row = [ep, tot / len(tr_i), "", "", time.time() - t0]
        if (ep + 1) % a.eval_every == 0 or ep + 1 == a.epochs:
            ious = evaluate(net, va_imgs, va_masks)
            row[2:4] = [f"{ious.mean():.4f}", f"{ious.min():.4f}"]
        logf.write(",".join(str(v) for v in row) + "\n")
        logf.flush()
        torch.save({"net": net.state_dict(), "opt": opt.state_dict(),
                    "sched": sched.state_dict(), "gen": g.get_state(), "epoch": ep}, ck)

    ious = evaluate(net, va_imgs, va_masks)
    with open(a.out / "val_iou.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["frame", "iou"])
        wr.writerows([[int(n), f"{v:.5f}"] for n, v in zip(val_n, ious)])
    net.eval()
    dummy = torch.zeros(1, 1, SHAPE[1], SHAPE[0])
    torch.onnx.export(net, (dummy,), str(a.out / "cavitation_unet.onnx"), opset_version=17,
                      input_names=["image"], output_names=["logit"],
                      dynamic_axes={"image": {0: "batch"}, "logit": {0: "batch"}},
                      dynamo=False)
    logf.write(f"# final val IoU mean={ious.mean():.4f} min={ious.min():.4f}\n")
    logf.close()
    finalize(a.out, a.data, a)


if __name__ == "__main__":
    main()
