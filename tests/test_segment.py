"""Tests of cavilib.segment: classical segmenter on synthetic frames with known masks,
regionprops closed forms, the §3.5.1 object filter, relabelling and error paths."""
from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest

from cavilib.errors import InputError, ParamsError
from functools import partial

from cavilib.segment import (as_gray, contrast_map, detect_polarity, filter_objects,
                             masks_to_labels, regionprops_table, relabel)
from cavilib.segment import segment as _segment

# these tests are of the classical segmenter (the default is the learned one: tests/test_unet.py)
segment = partial(_segment, method="classical")


# ---------------------------------------------------------------- synthetic frames with truth
def _background(shape, level):
    """Unevenly lit foil: a tilt, a cosine across rows and a vignetting bowl (+-40 counts)."""
    rows, cols = shape
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    return (level + 35.0 * (xx / cols - 0.5) + 20.0 * np.cos(np.pi * yy / rows)
            - 25.0 * (((xx - 0.6 * cols) / cols) ** 2 + ((yy - 0.4 * rows) / rows) ** 2))


def _place(shape, n, rng, rmin, rmax, margin=6):
    rows, cols = shape
    centres, radii = [], []
    while len(centres) < n:
        r = rng.uniform(rmin, rmax)
        c = np.array([rng.uniform(r + margin, cols - r - margin),
                      rng.uniform(r + margin, rows - r - margin)])
        if all(np.hypot(*(c - c2)) > r + r2 + 8 for c2, r2 in zip(centres, radii)):
            centres.append(c)
            radii.append(r)
    return np.array(centres), np.array(radii)


def frontlit(shape=(256, 400), n=10, seed=0, noise=3.0, core=(10, 30)):
    """Strobe front-lit bubbles: elliptic, bright rim ring, core darker than the background and
    a specular dot, on an unevenly lit noisy mid-grey background. Returns uint8 frame, truth."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    img = _background(shape, 120.0)
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    centres, radii = _place(shape, n, rng, 6, 14)
    truth = np.zeros((n,) + shape, bool)
    for k, ((cx, cy), r) in enumerate(zip(centres, radii)):
        ax, ay = r * rng.uniform(0.85, 1.0), r * rng.uniform(0.85, 1.0)
        d = np.sqrt(((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2)
        truth[k] = d <= 1.0
        img = np.where(d <= 0.72, img - rng.uniform(*core), img)
        img = np.where((d > 0.72) & (d <= 1.0), img + rng.uniform(40, 70), img)
        img = np.where(np.hypot(xx - cx + 0.35 * ax, yy - cy + 0.35 * ay) <= 1.6, img + 80, img)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.8) + rng.normal(0, noise, shape)
    return np.clip(img, 0, 255).astype(np.uint8), truth


def backlit(shape=(256, 400), n=10, seed=1, noise=3.0):
    """Shadowgraphy: dark disks on a light, unevenly lit background."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    img = _background(shape, 190.0)
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    centres, radii = _place(shape, n, rng, 5, 13)
    truth = np.stack([np.hypot(xx - cx, yy - cy) <= r for (cx, cy), r in zip(centres, radii)])
    img = np.where(truth.any(axis=0), img * 0.35, img)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.8) + rng.normal(0, noise, shape)
    return np.clip(img, 0, 255).astype(np.uint8), truth


def per_bubble_iou(labels, truth):
    """IoU of each truth bubble with the label that covers most of it (0 if missed)."""
    out = []
    for t in truth:
        ids = labels[t]
        ids = ids[ids > 0]
        if ids.size == 0:
            out.append(0.0)
            continue
        m = labels == np.bincount(ids).argmax()
        out.append((m & t).sum() / (m | t).sum())
    return np.array(out)


# ---------------------------------------------------------------- classical segmenter
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frontlit_bubbles_recovered(seed):
    img, truth = frontlit(seed=seed)
    z, _ = contrast_map(as_gray(img))
    assert detect_polarity(z) == "both"
    lab = segment(img)
    assert lab.dtype == np.int32 and lab.shape == img.shape
    iou = per_bubble_iou(lab, truth)
    assert iou.min() >= 0.8, iou           # observed: median 0.94-0.97, min 0.86-0.91
    assert np.median(iou) >= 0.9
    assert lab.max() == len(truth)          # no spurious objects, no bubble split in two
    np.testing.assert_array_equal(np.unique(lab), np.arange(lab.max() + 1))


@pytest.mark.parametrize("seed", [1, 2])
def test_backlit_dark_disks_recovered(seed):
    img, truth = backlit(seed=seed)
    z, _ = contrast_map(as_gray(img))
    assert detect_polarity(z) == "dark"
    lab = segment(img, polarity="auto")
    iou = per_bubble_iou(lab, truth)
    assert iou.min() >= 0.8 and np.median(iou) >= 0.95, iou
    assert lab.max() == len(truth)
    # forcing the wrong polarity finds nothing
    assert segment(img, polarity="bright").max() == 0


def test_background_is_unbiased_on_a_ramp_and_ignores_bubbles():
    from cavilib.segment import estimate_background
    yy, xx = np.mgrid[0:200, 0:300].astype(np.float32)
    ramp = 50 + 0.3 * xx - 0.2 * yy
    assert np.abs(estimate_background(ramp) - ramp).max() < 0.01     # up to the border
    spots = ramp.copy()
    spots[(np.hypot(xx - 100, yy - 100) <= 10) | (np.hypot(xx - 5, yy - 190) <= 10)] -= 80
    z, sigma = contrast_map(spots + np.random.default_rng(0).normal(0, 2, spots.shape))
    assert abs(sigma - 2.0) < 0.15
    away = (np.hypot(xx - 100, yy - 100) > 16) & (np.hypot(xx - 5, yy - 190) > 16)
    assert np.abs(z[away]).max() < 6.0                     # no halo beyond the spots
    assert np.all(z[np.hypot(xx - 5, yy - 190) <= 8] < -20)  # border spot fully detected


def test_weak_core_is_filled_from_the_rim():
    img, truth = frontlit(seed=4, core=(0, 3))     # core at the background level
    lab = segment(img)
    iou = per_bubble_iou(lab, truth)
    assert iou.min() >= 0.8, iou
    assert not segment(img, fill_holes=False, closing_px=0).astype(bool)[truth.any(axis=0)].all()


def test_dtypes_and_colour_give_the_same_labels():
    img, _ = frontlit(seed=5)
    ref = segment(img)
    for other in (img.astype(np.uint16) * 257, img.astype(np.float32) / 255.0,
                  np.repeat(img[..., None], 3, axis=2)):
        np.testing.assert_array_equal(segment(other) > 0, ref > 0)


def test_input_not_modified():
    img, _ = frontlit(seed=6)
    before = img.copy()
    segment(img, split_touching=True)
    np.testing.assert_array_equal(img, before)


def test_watershed_splits_touching_disks_only_when_asked():
    yy, xx = np.mgrid[0:120, 0:160]
    pair = (np.hypot(xx - 60, yy - 60) <= 15) | (np.hypot(xx - 88, yy - 60) <= 15)
    img = np.where(pair, 60.0, 180.0) + np.random.default_rng(0).normal(0, 2, pair.shape)
    assert segment(img).max() == 1
    lab = segment(img, split_touching=True, split_min_distance_px=6)
    assert lab.max() == 2
    assert lab[60, 50] != lab[60, 98] and lab[60, 50] > 0 and lab[60, 98] > 0


def test_min_area_removes_small_objects():
    img = np.full((80, 80), 100.0) + np.random.default_rng(1).normal(0, 2, (80, 80))
    img[10:13, 10:13] = 200.0    # 9 px
    img[40:50, 40:50] = 200.0    # 100 px
    assert segment(img, min_area_px=20).max() == 1
    assert segment(img, min_area_px=0, closing_px=0).max() == 2


def test_segment_errors():
    img = np.zeros((32, 32), np.uint8)
    with pytest.raises(ParamsError, match="polarity"):
        segment(img, polarity="light")
    with pytest.raises(ParamsError, match="method"):
        segment(img, method="otsu")
    with pytest.raises(ParamsError, match="unknown option"):
        segment(img, backgroud_px=30)
    with pytest.raises(ParamsError, match="model"):
        segment(img, method="sam")
    with pytest.raises(ParamsError, match="low"):
        segment(img, low=5, high=3)
    with pytest.raises(InputError, match="numpy array"):
        segment([[1, 2], [3, 4]])
    with pytest.raises(InputError, match="shape"):
        segment(np.zeros((32, 32, 2)))
    with pytest.raises(InputError, match="NaN"):
        segment(np.full((32, 32), np.nan))
    with pytest.raises(InputError, match="8x8"):
        segment(np.zeros((4, 40)))


# ---------------------------------------------------------------- measurement
def test_regionprops_closed_forms():
    lab = np.zeros((200, 300), np.int32)
    yy, xx = np.mgrid[0:200, 0:300]
    disk = np.hypot(xx - 80.0, yy - 70.0) <= 20
    lab[disk] = 7
    a, b, th = 40.0, 15.0, np.deg2rad(30.0)
    u = (xx - 200) * np.cos(th) + (yy - 120) * np.sin(th)
    v = -(xx - 200) * np.sin(th) + (yy - 120) * np.cos(th)
    ell = (u / a) ** 2 + (v / b) ** 2 <= 1
    lab[ell] = 3
    lab[0:5, 290:300] = 12
    img = np.where(lab == 7, 50.0, 10.0)
    p = regionprops_table(lab, image=img)
    assert list(p["label"]) == [3, 7, 12]
    d, e, r = p.set_index("label").loc[7], p.set_index("label").loc[3], p.set_index("label").loc[12]
    assert d.area_px == disk.sum() and abs(d.area_px - np.pi * 400) / (np.pi * 400) < 0.01
    assert abs(d.x_px - 80) < 1e-9 and abs(d.y_px - 70) < 1e-9
    assert abs(d.major_axis_px - 40) < 0.5 and abs(d.minor_axis_px - 40) < 0.5
    assert d.eccentricity < 0.05 and d.mean_intensity == 50.0 and not d.touches_border
    assert (d.x0_px, d.y0_px, d.x1_px, d.y1_px) == (60, 50, 101, 91)
    assert abs(e.major_axis_px - 2 * a) < 1.0 and abs(e.minor_axis_px - 2 * b) < 1.0
    assert abs(e.eccentricity - np.sqrt(1 - (b / a) ** 2)) < 0.01
    assert abs(e.orientation_rad - th) < 0.01 and e.mean_intensity == 10.0
    assert r.touches_border and (r.x1_px, r.y0_px, r.area_px) == (300, 0, 50)
    empty = regionprops_table(np.zeros((10, 10), np.int32))
    assert len(empty) == 0 and "area_px" in empty.columns
    with pytest.raises(InputError):
        regionprops_table(np.zeros((10, 10)))
    with pytest.raises(InputError, match="match"):
        regionprops_table(lab, image=np.zeros((20, 20)))


def test_masks_to_labels_puts_smaller_on_top():
    m = np.zeros((3, 20, 20), bool)
    m[0, 5:8, 5:8] = True          # small, inside the big one
    m[1, 0:15, 0:15] = True        # big
    m[2, 16:19, 16:19] = True
    lab = masks_to_labels(m)
    assert lab[6, 6] == 1 and lab[2, 2] == 2 and lab[17, 17] == 3 and lab[19, 0] == 0
    assert masks_to_labels(np.zeros((0, 4, 5), bool)).shape == (4, 5)


# ---------------------------------------------------------------- object filter
def _scene():
    """Label image of 14 disk bubbles (r 5-12 px) + a huge interior blob + a long streak + a thin
    ring (reflection-like) + a foil band on the bottom border. Returns labels and the ids."""
    rng = np.random.default_rng(3)
    shape = (400, 640)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    lab = np.zeros(shape, np.int32)
    k = 0
    for i in range(14):
        k += 1
        cx, cy = 40 + 40 * i, 40 + 30 * (i % 3)
        lab[np.hypot(xx - cx, yy - cy) <= rng.uniform(5, 12)] = k
    huge, streak, ring, foil = k + 1, k + 2, k + 3, k + 4
    lab[np.hypot(xx - 200, yy - 250) <= 60] = huge
    lab[200:203, 400:520] = streak
    rr = np.hypot(xx - 560, yy - 250)
    lab[(rr <= 22) & (rr > 19.5)] = ring
    lab[360:400, :] = foil
    return lab, list(range(1, k + 1)), {"huge": huge, "streak": streak, "ring": ring,
                                        "foil": foil}


def test_filter_objects_removes_foil_reflections_and_keeps_bubbles():
    lab, bubbles, other = _scene()
    props = regionprops_table(lab)
    kept, removed = filter_objects(props)
    assert sorted(kept["label"]) == bubbles
    why = removed.set_index("label")["reason"]
    assert why[other["huge"]] == "zscore"
    assert why[other["streak"]] == "elongated"
    assert why[other["ring"]] == "ransac"
    assert why[other["foil"]].startswith("border")
    assert set(kept.columns) >= {"z_log_area", "ransac_resid"}
    # without RANSAC the ring (a bubble-sized, non-compact object) survives
    kept2, _ = filter_objects(props, ransac=False)
    assert other["ring"] in set(kept2["label"])
    # relabel keeps exactly the bubbles, renumbered 1..n, input untouched
    before = lab.copy()
    out = relabel(lab, kept["label"])
    np.testing.assert_array_equal(lab, before)
    assert out.max() == len(bubbles) and out.dtype == np.int32
    np.testing.assert_array_equal(out > 0, np.isin(lab, bubbles))
    np.testing.assert_array_equal(relabel(lab, [3, 5], renumber=False)[lab == 5], 5)


def test_plain_zscore_argument_small_population():
    """With 9 bubbles + 1 huge object a plain z-score peaks at (n-1)/sqrt(n) = 2.85 < 3; the
    robust score used here still flags it."""
    area = np.r_[np.full(9, 200.0) * np.linspace(0.8, 1.2, 9), 5e4]
    props = pd.DataFrame({"label": np.arange(1, 11), "area_px": area,
                          "major_axis_px": 2 * np.sqrt(area / np.pi),
                          "minor_axis_px": 2 * np.sqrt(area / np.pi), "touches_border": False})
    la = np.log(area)
    assert ((la - la.mean()) / la.std()).max() < 3.0
    kept, removed = filter_objects(props)
    assert list(removed["label"]) == [10] and len(kept) == 9


def test_filter_end_to_end_on_a_frame():
    img, truth = frontlit(seed=7, shape=(260, 480), n=12)
    # extend the frame with a bright foil band along the bottom edge (40 rows)
    band = np.clip(img[-40:][::-1].astype(np.float32) + 90.0, 0, 255).astype(np.uint8)
    img = np.vstack([img, band])
    truth = np.concatenate([truth, np.zeros((len(truth), 40, 480), bool)], axis=1)
    img = img.astype(np.float32)
    streak = np.zeros(img.shape, bool)
    streak[100:103, 300:420] = True          # window reflection streak (3 x 120 px)
    streak &= ~truth.any(axis=0)
    img[streak] += 90.0
    img = np.clip(img, 0, 255).astype(np.uint8)
    lab = segment(img)
    kept, removed = filter_objects(regionprops_table(lab, image=img))
    clean = relabel(lab, kept["label"])
    iou = per_bubble_iou(clean, truth)
    assert clean.max() == len(truth) and iou.min() >= 0.8, (iou, removed)
    assert {"border", "elongated"} <= set("+".join(removed["reason"]).split("+"))


def test_filter_errors_and_small_populations():
    with pytest.raises(InputError, match="lacks column"):
        filter_objects(pd.DataFrame({"area_px": [1.0]}))
    with pytest.raises(InputError):
        filter_objects(np.zeros(3))
    props = regionprops_table(_scene()[0])
    with pytest.raises(ParamsError):
        filter_objects(props, z_side="lower")
    few = props.iloc[:3]
    kept, removed = filter_objects(few)        # statistics skipped below min_objects
    assert len(kept) == 3 and len(removed) == 0
    with pytest.raises(InputError):
        relabel(np.zeros((4, 4)), [1])


# ---------------------------------------------------------------- sub-pixel edges (stage 04)
def _small_rim_bubbles(seed, sigma_psf=0.8, ss=4, shape=(160, 240)):
    """Small front-lit bubbles (radius 2.5-6 px) rendered at ss x ss supersampling: core darker
    than the foil, a bright rim over the outer 30 % of the radius up to the edge, optics blur
    ``sigma_psf`` [px], shot-like noise. Returns uint8 frame, exact areas [px], centres."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    yy, xx = (np.mgrid[0:rows * ss, 0:cols * ss] + 0.5) / ss - 0.5   # pixel centres at integers
    rad = np.full(xx.shape, 90.0)
    centres, areas = [], []
    for gy in range(3):
        for gx in range(5):
            cx, cy = 24 + 48 * gx + rng.uniform(-3, 3), 27 + 53 * gy + rng.uniform(-3, 3)
            a, b = rng.uniform(2.5, 6.0), rng.uniform(2.5, 6.0)
            q = np.hypot((xx - cx) / a, (yy - cy) / b)
            rad = np.where(q < 0.7, 72.0, rad)
            rad = np.where((q >= 0.7) & (q < 1.0), 190.0, rad)
            centres.append((cx, cy))
            areas.append(np.pi * a * b)
    img = rad.reshape(rows, ss, cols, ss).mean(axis=(1, 3)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), sigma_psf) + rng.normal(0, 2.0, shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), np.array(areas), np.array(centres)


def _area_errors(lab, areas, centres):
    out = []
    for (cx, cy), a in zip(centres, areas):
        v = lab[int(round(cy)), int(round(cx))]
        out.append((np.count_nonzero(lab == v) - a) / a if v else np.nan)
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1])
def test_local_edge_on_deconvolved_image_removes_the_rim_bias(seed):
    """A rim narrower than the blur is a ridge: its half-maximum lies outside the bubble. On
    these 20-110 px bubbles (rim 30 % of the radius, PSF 0.8 px) the object-level cut (default)
    overestimates the area by 35-40 % (median); the edge at half the local plateau of the
    Wiener-deconvolved image (known PSF) by 6-9 % (asserted < 13 %; the rim of the smallest is
    still not resolved after deconvolution). At most one of the 15 rings stays open (its core
    unfilled: the centre pixel is then background)."""
    img, areas, centres = _small_rim_bubbles(seed)
    old = _area_errors(segment(img, min_area_px=6), areas, centres)
    lab, margin = segment(img, min_area_px=6, edge_mode="local", psf_sigma_px=0.8,
                          closing_px=2, return_margin=True)
    new = _area_errors(lab, areas, centres)
    assert np.all(np.isfinite(old)) and np.count_nonzero(~np.isfinite(new)) <= 1
    assert np.median(old) > 0.25
    assert 0.0 < np.nanmedian(new) < 0.13 and np.nanmedian(new) < np.median(old) / 3
    # the margin agrees with the labels at pixel centres
    assert margin.dtype == np.float32 and np.all((margin > 0) == (lab > 0))
    # the default call is unchanged by the new options (backward compatible)
    np.testing.assert_array_equal(segment(img, min_area_px=6),
                                  segment(img, min_area_px=6, edge_mode="object"))


def test_sample_labels_subpixel_intersection_is_unbiased():
    """Two views of one disk (radius 3 px) rasterised at independent sub-pixel offsets (8
    pairs). Testing points against the pixel masks and intersecting the views loses
    ~perimeter/6 px2 (observed -12 %); the sub-pixel margin, interpolated bicubically, keeps
    the intersection within 2 % of pi R**2 (observed -0.5..0 %); a single view is unbiased
    either way."""
    from cavilib.segment import consistent_margin, sample_labels
    R = 3.0
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:40, 0:50].astype(float)
    res = {"nearest": [], "subpixel": []}
    for _ in range(8):
        pts = rng.uniform(-2 * R, 2 * R, (20000, 2))
        offs = rng.uniform(12, 28, (2, 2))
        for mode in res:
            keep = np.ones(len(pts), bool)
            for off in offs:
                signed = R - np.hypot(xx - off[0], yy - off[1])      # > 0 inside [px]
                lab = (signed > 0).astype(np.int32)
                mg = consistent_margin(lab, signed) if mode == "subpixel" else None
                keep &= sample_labels(lab, mg, pts + off) == 1
            res[mode].append(keep.mean() * (4 * R) ** 2 / (np.pi * R ** 2))
    assert np.mean(res["nearest"]) < 0.93                # the pixel-mask undercount
    assert abs(np.mean(res["subpixel"]) - 1.0) < 0.02
    # points outside the image get 0; NaN points get 0
    lab = np.ones((10, 10), np.int32)
    out = sample_labels(lab, consistent_margin(lab, np.ones((10, 10))),
                        np.array([[-3.0, 2.0], [np.nan, 1.0], [4.2, 4.7]]))
    np.testing.assert_array_equal(out, [0, 0, 1])


def test_subpixel_options_errors():
    from cavilib.segment import consistent_margin, deconvolve_gaussian
    img, _, _ = _small_rim_bubbles(0)
    with pytest.raises(ParamsError, match="psf_sigma_px"):
        deconvolve_gaussian(img, -1.0)
    with pytest.raises(ParamsError, match="psf_regularisation"):
        deconvolve_gaussian(img, 0.8, regularisation=0.0)
    with pytest.raises(ParamsError, match="edge_mode"):
        segment(img, edge_mode="gradient")
    with pytest.raises(ParamsError, match="edge_fraction"):
        segment(img, edge_mode="local", edge_fraction=1.5)
    with pytest.raises(InputError, match="margin"):
        consistent_margin(np.zeros((4, 4), np.int32), np.zeros((3, 4)))
    # deconvolving what was blurred by the same PSF sharpens it back (flux is conserved)
    x = np.zeros((64, 64), np.float32)
    x[30:34, 30:34] = 100.0
    b = cv2.GaussianBlur(x, (0, 0), 0.8)
    d = deconvolve_gaussian(b, 0.8, regularisation=1e-4)
    assert np.abs(d - x).max() < 0.35 * np.abs(b - x).max()
    assert abs(d.sum() - x.sum()) < 1e-3 * x.sum()


# ---------------------------------------------------------------- reference background (issue 6)
def _sheet_scene(shape=(256, 400), seed=0, gain=1.0, noise=3.0, n_refs=8):
    """A sheet cavity far larger than the median window (an ellipse 340 x 250 px, > 4 x 64 px,
    ~60 % of the frame, bright and mottled) plus small front-lit bubbles beside it, on the
    unevenly lit foil, lit with a strobe gain ``gain``; and a reference: the median of ``n_refs``
    bubble-free frames with their own noise at gain 1. Returns (frame uint8, sheet truth, bubble
    truth, reference float32)."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    bg = _background(shape, 110.0)
    sheet = ((xx - 225) / 170) ** 2 + ((yy - 128) / 125) ** 2 <= 1
    tex = 1.0 + 0.12 * np.sin(xx / 9.0 + 1.0) * np.cos(yy / 13.0)
    scene = np.where(sheet, 205.0 * tex, bg)
    bub = np.zeros(shape, bool)
    for cx, cy, r in ((30, 40, 9), (32, 120, 7), (28, 205, 11)):     # left of the sheet
        d = np.hypot(xx - cx, yy - cy) / r
        bub |= d <= 1
        scene = np.where(d <= 0.7, scene - 20, np.where(d <= 1, scene + 55, scene))

    def expose(radiance, g, r):
        img = cv2.GaussianBlur((radiance * g).astype(np.float32), (0, 0), 0.8)
        return np.clip(np.round(img + r.normal(0, noise, shape)), 0, 255).astype(np.uint8)
    frame = expose(scene, gain, rng)
    refs = np.stack([expose(bg, 1.0, np.random.default_rng([seed, 99, k])) for k in range(n_refs)])
    return frame, sheet, bub, np.median(refs, axis=0).astype(np.float32)


def _iou(a, b):
    return np.count_nonzero(a & b) / np.count_nonzero(a | b)


def test_reference_recovers_a_sheet_the_median_window_misses():
    """A sheet 340 x 250 px (> 4 x background_px = 64): the running median takes it for
    background (IoU ~0.2); against the reference image it is segmented whole (IoU > 0.95),
    and the small bubbles beside it are still found."""
    frame, sheet, bub, ref = _sheet_scene(gain=1.03)
    truth = sheet | bub
    lab_med = segment(frame, background_px=64)
    lab_ref = segment(frame, background_px=64, background=ref)
    assert _iou(lab_med > 0, sheet) < 0.5
    big = np.bincount(lab_ref[sheet]).argmax()
    assert big > 0 and _iou(lab_ref == big, sheet) > 0.95
    assert _iou(lab_ref > 0, truth) > 0.93
    found = [lab_ref[bub & (np.hypot(*np.mgrid[0:256, 0:400][::-1]
                                      - np.array([cx, cy])[:, None, None]) < 3)].max() > 0
             for cx, cy in ((30, 40), (32, 120), (28, 205))]
    assert all(found)
    # local edge mode with deconvolution (the stage's settings) takes the same reference path
    lab_loc = segment(frame, background=ref, edge_mode="local", psf_sigma_px=0.8, closing_px=2)
    assert _iou(lab_loc > 0, truth) > 0.93


@pytest.mark.parametrize("gain", [0.88, 0.97, 1.01, 1.06, 1.15])
def test_reference_gain_under_flicker(gain):
    """The strobe gain is recovered to < 0.3 % although the sheet covers ~55 % of the frame
    (a plain ratio median would land on the sheet), and the noise to ~10 %: frame noise 3 plus
    the reference's (median of 8: ~1.25 x 3 / sqrt 8), sqrt(9 + 1.8) = 3.3 counts."""
    from cavilib.segment import reference_gain
    frame, sheet, bub, ref = _sheet_scene(seed=4, gain=gain)
    assert sheet.mean() > 0.5
    g, sigma, objects = reference_gain(frame.astype(np.float32), ref)
    assert abs(g - gain) < 0.003 * gain
    # (not gain 1.00 exactly: integer frame - half-integer median reference puts the residual
    # on a 0.5-count lattice and its MAD rounds to 2.0, sigma 2.97; remapped references are
    # off the lattice)
    assert 3.0 < sigma < 3.6
    bgpx = ~cv2.dilate((sheet | bub).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    # the foil: only the 3-sigma noise outliers (0.27 %) dilated 5 x 5, ~7 %, are masked
    assert objects[sheet].mean() > 0.99 and objects[bgpx].mean() < 0.12
    z, s2, g2 = contrast_map(as_gray(frame), reference=ref, return_gain=True)
    assert g2 == pytest.approx(g) and s2 == pytest.approx(sigma)
    assert abs(np.median(z[bgpx])) < 0.1
    if abs(gain - 1) > 0.05:     # without the gain fit the foil is off by ~ (gain - 1) x 110
        z1, _ = contrast_map(as_gray(frame), reference=ref, fit_gain=False)
        assert abs(np.median(z1[bgpx])) > 1.0


def test_reference_errors():
    frame, _, _, ref = _sheet_scene(shape=(64, 96))
    with pytest.raises(InputError, match="same"):
        segment(frame, background=ref[:, :-1])
    with pytest.raises(InputError, match="dtype"):
        segment(frame, background=ref > 50)
    with pytest.raises(InputError, match="numpy array"):
        segment(frame, background=ref.tolist())
    with pytest.raises(InputError, match="black"):
        segment(frame, background=np.zeros_like(ref))
    with pytest.raises(InputError, match="NaN"):
        segment(frame, background=np.where(ref > 120, np.nan, ref))
    with pytest.raises(InputError, match="colour"):
        segment(frame, background=np.dstack([ref] * 3))
    with pytest.raises(ParamsError, match="unknown option"):
        segment(frame, reference=ref)
    # a reference of the right shape in another dtype gives the same labels
    a = segment(frame, background=ref)
    b = segment(frame, background=np.round(ref).astype(np.uint16))
    assert _iou(a > 0, b > 0) > 0.98


def test_prepared_reference_gives_the_same_labels_and_checks_its_options():
    """A video's reference is filtered once (prepare_reference), with the same result as the raw
    image filtered per frame; a reference prepared with other options or for another size is
    refused."""
    from cavilib.segment import prepare_reference
    frame, _, _, ref = _sheet_scene(shape=(96, 128))
    opts = dict(edge_mode="local", psf_sigma_px=0.8, closing_px=2, return_margin=True)
    lab_raw, m_raw = segment(frame, background=ref, **opts)
    prep = prepare_reference(ref, psf_sigma_px=0.8)
    lab_prep, m_prep = segment(frame, background=prep, **opts)
    np.testing.assert_array_equal(lab_raw, lab_prep)
    np.testing.assert_array_equal(m_raw, m_prep)
    assert not prep.smoothed.flags.writeable
    with pytest.raises(ParamsError, match="same options"):
        segment(frame, background=prepare_reference(ref), **opts)     # psf 0 vs 0.8
    with pytest.raises(InputError, match="same"):
        segment(frame[:, :-1], background=prep, **opts)
    with pytest.raises(InputError, match="grey"):
        prepare_reference(np.dstack([ref] * 3))
