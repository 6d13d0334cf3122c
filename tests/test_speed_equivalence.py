"""The fast paths of issue 14 give the numbers of the straightforward ones: the sensor's noise
has the closed-form mean and variance, the label downsampling and the running median are exact,
the float32 Wiener deconvolution matches a float64 FFT, and the subsampled gain fit recovers a
known gain and noise; the analysis' medians, hysteresis, region properties and sub-pixel
sampling equal their definitions."""
import cv2
import numpy as np
import pytest
from scipy import ndimage

from cavilib.segment import (_group_quantile, _median_filter, deconvolve_gaussian,
                             reference_gain, sample_margin)
from cavilib.synth.bubbles import _downsample_labels
from cavilib.synth.imaging import sensor_image


def test_sensor_noise_has_the_closed_form_mean_and_variance():
    rng = np.random.default_rng(0)
    level, full, read, exposure = 0.5, 8000.0, 12.0, 0.85
    img = sensor_image(np.full((800, 1200), level, np.float32), 2, rng=rng, blur_px=0.0,
                       full_well_e=full, read_noise_e=read, exposure=exposure)
    e = level * exposure * full                       # electrons
    scale = 255.0 / full                              # counts per electron
    assert abs(img.mean() - e * scale) < 0.02
    var = (e + read ** 2) * scale ** 2 + 1.0 / 12.0   # shot + read + quantisation
    assert abs(img.var() / var - 1.0) < 0.02


def test_downsample_labels_majority_and_checkerboard_ties():
    lab = np.zeros((4, 4), np.int32)
    lab[0:2, 0:2] = 5                                 # full block -> labelled
    lab[0, 2:4] = 7                                   # half a block, pixel (0, 1): r+c odd
    lab[2, 2:4] = 9                                   # half a block, pixel (1, 1): r+c even
    out = _downsample_labels(lab, 2)
    np.testing.assert_array_equal(out, [[5, 0], [0, 9]])
    lab = np.zeros((3, 3), np.int32)
    lab[0, 1], lab[1, 0], lab[1, 1], lab[2, 0] = 2, 3, 3, 4   # 4 of 9: not a majority
    assert _downsample_labels(lab, 3)[0, 0] == 0
    lab[2, 2] = 4                                     # 5 of 9: the first sample's label
    assert _downsample_labels(lab, 3)[0, 0] == 2


def test_running_median_and_group_quantile_are_exact():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(57, 83)).astype(np.float32)
    for k in (3, 9, 11):
        np.testing.assert_array_equal(_median_filter(a, k),
                                      ndimage.median_filter(a, size=k, mode="nearest"))
    g = rng.integers(0, 40, 3000)
    v = rng.gamma(2.0, 3.0, 3000).astype(np.float32) + 3
    got = _group_quantile(v, g, 41, 0.9)
    for j in range(40):
        vals = np.sort(v[g == j])
        assert got[j] == vals[int(np.floor(0.9 * (vals.size - 1)))]
    assert got[40] == 0


def test_deconvolution_matches_a_float64_fft():
    """Against a float64 FFT of the image padded by 150 px (point-symmetric reflection, as good
    as unpadded truth here): the float32 DFT at an optimal size, with its narrower padding, is
    off by < 0.05 counts beyond 40 px of the border (observed 0.033; the previous float64 FFT
    with its 12 px padding: 0.031) and < 0.7 at the border (0.58; before 0.57)."""
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:301, 0:457]
    img = (100 + 0.2 * xx + 60 * (np.hypot(xx - 200, yy - 150) < 30)
           + rng.normal(0, 1, xx.shape)).astype(np.float32)
    sigma, k, pad = 0.8, 0.01, 150
    gp = np.pad(img.astype(np.float64), pad, mode="reflect", reflect_type="odd")
    fy = np.fft.fftfreq(gp.shape[0])[:, None]
    fx = np.fft.rfftfreq(gp.shape[1])[None, :]
    H = np.exp(-2 * np.pi ** 2 * sigma ** 2 * (fx ** 2 + fy ** 2))
    want = np.fft.irfft2(np.fft.rfft2(gp) * (H / (H * H + k)), s=gp.shape)[pad:-pad, pad:-pad]
    got = deconvolve_gaussian(img, sigma, regularisation=k)
    assert got.dtype == np.float32 and got.shape == img.shape
    err = np.abs(got - want)
    assert err[40:-40, 40:-40].max() < 0.05
    assert err.max() < 0.7
    assert np.median(err) < 0.01


def test_subsampled_gain_fit_recovers_gain_and_noise():
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:800, 0:1280]
    ref = (120 + 40 * np.cos(xx / 300.0) * np.sin(yy / 200.0)).astype(np.float32)
    img = 1.037 * ref + rng.normal(0, 2.0, ref.shape).astype(np.float32)
    img[(xx - 600) ** 2 + (yy - 400) ** 2 < 120 ** 2] += 50     # a large object
    gain, sigma, objects = reference_gain(img, ref)
    assert abs(gain - 1.037) < 1e-3
    assert abs(sigma - 2.0) < 0.05
    assert objects[400, 600] and not objects[50, 50]


def test_sample_margin_interpolates_only_candidates():
    lab = np.zeros((40, 40), np.int32)
    lab[10:20, 10:20] = 1
    margin = np.where(lab > 0, 1.0, -1.0).astype(np.float32)
    px = np.array([[15.0, 15.0], [19.6, 15.0], [30.0, 30.0], [-5.0, 3.0]])
    cand, m = sample_margin(lab, margin, px)
    np.testing.assert_array_equal(cand, [1, 1, 0, 0])
    assert m[0] == 1.0 and -1.0 < m[1] < 0.0 and m[2] == -1.0 and m[3] == -1.0


def test_box_rendering_equals_whole_frame_integration(monkeypatch):
    """render_frame integrates and downsamples only the boxes that hold a bubble, in persistent
    buffers restored after each frame: the pixel radiance and the truth labels equal those of
    the whole supersampled frame, and a frame rendered again after others is identical."""
    from cavilib.params import load
    from cavilib.synth import bubbles
    from cavilib.synth.imaging import block_mean
    p = load("params/ci.yaml", twin__image_size=[320, 200], twin__refraction=False,
             twin__bubbles__n_frames=6)
    v1, _ = bubbles.stereo_video(p)
    seen = {}

    def capture(pix, **kw):
        seen["pix"] = pix.copy()
        return np.zeros(pix.shape, np.uint8)
    monkeypatch.setattr(bubbles, "expose_pixels", capture)
    view = bubbles.foil_view(v1.camera, v1.window, v1.world.pose, v1.ss)
    n_boxes = 0
    for i in range(len(v1)):
        _, lab = v1.render(i)
        rad = view.background.copy()
        full_lab = np.zeros(rad.shape, np.int32)
        dirty = []
        bubbles._paint(v1.world, v1.time_s(i), view, rad, full_lab, dirty)
        n_boxes += len(dirty)
        np.testing.assert_array_equal(seen["pix"], block_mean(rad, v1.ss))
        np.testing.assert_array_equal(lab, bubbles._downsample_labels(full_lab, v1.ss))
    assert n_boxes > 10                               # the frames do hold bubbles
    # the buffers are back to the background: frame 2 again is frame 2
    monkeypatch.undo()
    a = v1.render(2)
    v1.render(4)
    b = v1.render(2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_downsample_labels_of_a_box_matches_the_whole_image():
    rng = np.random.default_rng(5)
    lab = (rng.random((40, 60)) < 0.5).astype(np.int32) * 3
    full = _downsample_labels(lab, 2)
    for r0, c0 in ((0, 0), (2, 4), (4, 2), (6, 10)):   # odd and even pixel origins
        part = _downsample_labels(lab[r0:r0 + 20, c0:c0 + 30], 2, origin=(r0 // 2, c0 // 2))
        np.testing.assert_array_equal(part, full[r0 // 2:r0 // 2 + 10, c0 // 2:c0 // 2 + 15])


def test_frames_rendered_in_threads_equal_serial_ones():
    """The work buffers are per thread: frames rendered concurrently (a Dask worker with
    several threads) are the frames rendered one after the other."""
    from concurrent.futures import ThreadPoolExecutor

    from cavilib.params import load
    from cavilib.synth import bubbles
    p = load("params/ci.yaml", twin__image_size=[320, 200], twin__refraction=False,
             twin__bubbles__n_frames=8)
    v1, _ = bubbles.stereo_video(p)
    serial = [v1.render(i) for i in range(8)]
    with ThreadPoolExecutor(4) as pool:
        threaded = list(pool.map(v1.render, range(8)))
    for (a, la), (b, lb) in zip(serial, threaded):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(la, lb)


# --- the analysis' fast paths (issue 14, analysis at camera speed) -----------------------------

def test_in_place_median_is_numpys_median():
    from cavilib.segment import _median_inplace, _robust_sigma
    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 4, 7, 64, 1001, 4096):
        for v in (rng.normal(0, 3, n), np.round(rng.normal(0, 3, n)), np.full(n, 2.5)):
            v = v.astype(np.float32)
            assert _median_inplace(v.copy()) == np.median(v)
            want = 1.4826 * float(np.median(np.abs(v - np.median(v))))
            if want > 0:
                assert _robust_sigma(v, v) == want


def test_hysteresis_is_the_connected_regions_with_a_strong_pixel():
    from cavilib.segment import _hysteresis
    rng = np.random.default_rng(12)
    s = cv2.GaussianBlur(rng.normal(0, 1, (120, 170)).astype(np.float32), (0, 0), 2.0) * 9
    lab, n = ndimage.label(s > 1.0, structure=np.ones((3, 3)))
    keep = np.zeros(n + 1, bool)
    keep[np.unique(lab[s > 2.5])] = True
    keep[0] = False
    assert 0 < keep.sum() < n                          # some regions kept, some dropped
    np.testing.assert_array_equal(_hysteresis(s, 1.0, 2.5), keep[lab].astype(np.uint8))


def test_regionprops_boxes_and_moments_of_known_shapes():
    from cavilib.segment import regionprops_table
    lab = np.zeros((60, 90), np.int32)
    lab[5:15, 10:30] = 7                               # a 20 x 10 rectangle
    lab[40:60, 70:90] = 3                              # a 20 x 20 square in the corner
    lab[30, 45] = 12                                   # a single pixel
    p = regionprops_table(lab)
    assert p["label"].tolist() == [3, 7, 12]
    assert p["area_px"].tolist() == [400, 200, 1]
    assert p[["x0_px", "y0_px", "x1_px", "y1_px"]].to_numpy().tolist() == [
        [70, 40, 90, 60], [10, 5, 30, 15], [45, 30, 46, 31]]
    assert p["touches_border"].tolist() == [True, False, False]
    np.testing.assert_allclose(p[["x_px", "y_px"]].to_numpy(), [[79.5, 49.5], [19.5, 9.5],
                                                                [45, 30]])
    # a w x h rectangle: second moments (w**2 - 1) / 12 -> major axis 4 sqrt((w**2 - 1) / 12)
    np.testing.assert_allclose(p["major_axis_px"][1], 4 * np.sqrt((20 ** 2 - 1) / 12))
    np.testing.assert_allclose(p["minor_axis_px"][1], 4 * np.sqrt((10 ** 2 - 1) / 12))
    for sl, (_, r) in zip(ndimage.find_objects(lab)[2:3], p.iloc[:1].iterrows()):
        assert (sl[1].start, sl[0].start, sl[1].stop, sl[0].stop) == (
            r.x0_px, r.y0_px, r.x1_px, r.y1_px)


def test_sample_margin_equals_a_point_by_point_evaluation():
    """The candidate label (the nearest pixel's, else the largest neighbour's) and the Keys
    bicubic margin, evaluated for each point by hand from the definition."""
    from cavilib.segment import _keys_weights, sample_margin
    rng = np.random.default_rng(13)
    lab = np.zeros((30, 40), np.int32)
    lab[5:12, 6:15] = 2
    lab[18:26, 20:33] = 5
    margin = rng.uniform(-1, 1, lab.shape).astype(np.float32)
    px = np.column_stack([rng.uniform(-2, 42, 400), rng.uniform(-2, 32, 400)])
    px[::37] = np.nan
    cand, m = sample_margin(lab, margin, px)
    grown = ndimage.grey_dilation(lab, size=(3, 3), mode="nearest")
    for (x, y), c, v in zip(px, cand, m):
        if not np.isfinite(x):
            assert c == 0 and v == -1.0
            continue
        r, q = int(np.floor(y + 0.5)), int(np.floor(x + 0.5))
        if not (0 <= r < 30 and 0 <= q < 40):
            assert c == 0 and v == -1.0
            continue
        want = lab[r, q] if lab[r, q] > 0 else grown[r, q]
        assert c == want
        if want == 0:
            assert v == -1.0
            continue
        xc, yc = np.clip(x, 0, 39), np.clip(y, 0, 29)
        x0, y0 = int(np.floor(xc)), int(np.floor(yc))
        wx, wy = _keys_weights(np.array(xc - x0)), _keys_weights(np.array(yc - y0))
        rows = np.clip(np.arange(y0 - 1, y0 + 3), 0, 29)
        cols = np.clip(np.arange(x0 - 1, x0 + 3), 0, 39)
        assert v == pytest.approx(float(wy @ margin[np.ix_(rows, cols)] @ wx), abs=1e-9)
