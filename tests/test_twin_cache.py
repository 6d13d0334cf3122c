"""The twin's cache keys: each part is keyed on exactly the params values that shape it, plus the
twin code's version, so nothing stale is reused and nothing is re-rendered needlessly."""
import json

import numpy as np
import pytest

from cavilib.params import load
from cavilib.synth import campaign
from cavilib.synth import cache
from cavilib.synth.campaign import ensure_calibration, twin_key


def _p(**kw):
    return load("params/ci.yaml", **kw)


def test_keys_cover_what_shapes_each_part_only():
    p = _p()
    base = {part: twin_key(p, part) for part in campaign.PART_KEYS}
    # the bubbles' frame count shapes the bubble and fast parts, not the boards or the laser
    q = _p(twin__bubbles__n_frames=7)
    assert twin_key(q, "calibration") == base["calibration"]
    assert twin_key(q, "dewarp") == base["dewarp"]
    assert twin_key(q, "laser") == base["laser"]
    assert twin_key(q, "bubbles") != base["bubbles"]
    # the calibration board shapes the calibration boards only
    q = _p(calibration__board__square_mm=6.0)
    assert twin_key(q, "calibration") != base["calibration"]
    assert twin_key(q, "dewarp") == base["dewarp"] and twin_key(q, "laser") == base["laser"]
    # the condition (the vacuum bulge of the window) shapes dewarp/laser, not the atmospheric boards
    q = _p(condition__sigma_ratio=0.9)
    assert twin_key(q, "calibration") == base["calibration"]
    assert twin_key(q, "dewarp") != base["dewarp"]
    # the analysis sections shape no twin part
    q = _p(cavities__segment__psf_sigma_px=0.5, executor__kind="process")
    assert {part: twin_key(q, part) for part in base} == base
    # the rig shapes everything
    q = _p(twin__lens_seed=8)
    assert all(twin_key(q, part) != k for part, k in base.items())


def test_code_version_is_in_the_key(monkeypatch):
    p = _p()
    k = twin_key(p, "calibration")
    monkeypatch.setattr(cache, "TWIN_VERSION", cache.TWIN_VERSION + 1)
    assert twin_key(p, "calibration") != k


def test_changed_board_rerenders_the_boards(tmp_path):
    """issue 17: changing calibration.board.square_mm and rerunning into the same folder reused
    the old boards (corner 3-D rms 38 mm)."""
    kw = dict(twin__calibration__n_calibration=4, twin__calibration__n_test=1,
              twin__image_size=[320, 200], twin__refraction=False)
    a = ensure_calibration(_p(**kw), tmp_path)
    ca = np.load(a["truth"])["calib_cam1_corners_px"].copy()
    img_a = a["images"]["calib"]["cam1"][0].read_bytes()
    b = ensure_calibration(_p(calibration__board__square_mm=4.0, **kw), tmp_path)
    cb = np.load(b["truth"])["calib_cam1_corners_px"]
    assert json.loads(b["truth_json"].read_text())["square_mm"] == 4.0
    assert b["images"]["calib"]["cam1"][0].read_bytes() != img_a
    assert not np.allclose(ca, cb)
    # and a change that does not shape the boards reuses them (same files, not rewritten)
    mtime = b["images"]["calib"]["cam1"][0].stat().st_mtime_ns
    ensure_calibration(_p(calibration__board__square_mm=4.0, twin__bubbles__n_frames=5, **kw),
                       tmp_path)
    assert b["images"]["calib"]["cam1"][0].stat().st_mtime_ns == mtime


def test_reference_background_rendered_once_and_read_back(tmp_path, monkeypatch):
    """The twin's reference backgrounds (8 renderings per camera) are cached in the twin folder,
    so the workers of a process pool read them instead of rendering them again."""
    from cavilib.synth import bubbles
    p = _p(twin__image_size=[240, 160], twin__refraction=False, twin__bubbles__n_frames=2)
    v1, _ = bubbles.stereo_video(p, twin_dir=tmp_path)
    ref = v1.reference(3)
    files = list((tmp_path / "bubbles").glob("reference_*.npy"))
    assert len(files) == 1
    direct = np.median(np.stack([v1.reference_frame(j) for j in range(3)]), axis=0)
    np.testing.assert_array_equal(ref, direct)

    def no_render(self, j):
        raise AssertionError("rendered again")
    monkeypatch.setattr(bubbles.BubbleVideo, "reference_frame", no_render)
    w1, _ = bubbles.stereo_video(p, twin_dir=tmp_path)
    np.testing.assert_array_equal(w1.reference(3), ref)
    # another frame count is another reference (and renders)
    with pytest.raises(AssertionError, match="rendered again"):
        w1.reference(2)


def test_foil_views_cached_on_disk_and_read_back_identical(tmp_path, monkeypatch):
    """The foil views (ray tables + surface coordinates) are built once per run folder: a new
    process (here: the in-memory cache cleared) reads them memory-mapped and renders the same."""
    from cavilib.synth import bubbles
    p = _p(twin__image_size=[240, 160], twin__bubbles__n_frames=2)
    v1, _ = bubbles.stereo_video(p, twin_dir=tmp_path)
    img, lab = v1.render(1)
    assert len(list((tmp_path / "views").glob("foilview_*"))) == 1
    bubbles._VIEW_CACHE.clear()

    def no_trace(*a, **k):
        raise AssertionError("foil view rebuilt")
    monkeypatch.setattr(bubbles, "foil_hits", no_trace)
    w1, _ = bubbles.stereo_video(p, twin_dir=tmp_path)
    img2, lab2 = w1.render(1)
    np.testing.assert_array_equal(img2, img)
    np.testing.assert_array_equal(lab2, lab)
    bubbles.set_view_cache(None)


def _renders_in_a_fresh_worker_without_tracing(video, frame, img, lab, monkeypatch):
    """Pickle ``video``, empty the module caches as a fresh worker has them, forbid ray tracing
    and check the unpickled copy renders ``frame`` as ``img``/``lab``."""
    import pickle

    from cavilib.synth import bubbles
    blob = pickle.dumps(video)
    bubbles._VIEW_CACHE.clear()           # as in a fresh worker process
    bubbles.set_view_cache(None)

    def no_trace(*a, **k):
        raise AssertionError("foil view rebuilt")
    monkeypatch.setattr(bubbles, "foil_hits", no_trace)
    img2, lab2 = pickle.loads(blob).render(frame)
    np.testing.assert_array_equal(img2, img)
    np.testing.assert_array_equal(lab2, lab)


def test_unpickled_video_reads_the_views_from_disk(tmp_path, monkeypatch):
    """A stereo video shipped to a worker process (pickled) reads its foil views from the run's
    disk cache: the worker starts with empty module caches and must not trace them again."""
    from cavilib.synth import bubbles
    p = _p(twin__image_size=[240, 160], twin__bubbles__n_frames=2)
    bubbles._VIEW_CACHE.clear()           # (a view from another test is not on this disk)
    v1, _ = bubbles.stereo_video(p, twin_dir=tmp_path)
    img, lab = v1.render(1)
    assert len(list((tmp_path / "views").glob("foilview_*"))) == 1
    _renders_in_a_fresh_worker_without_tracing(v1, 1, img, lab, monkeypatch)
    bubbles.set_view_cache(None)


def test_unpickled_fast_video_reads_its_view_from_disk(tmp_path, monkeypatch):
    """The fast camera's video of stage 05 (``ensure_fast``) keeps its foil view in the run's
    disk cache too: a copy shipped to a worker renders the same frame without tracing rays."""
    from cavilib.synth import bubbles
    from cavilib.synth.fastcam import ensure_fast
    p = _p(twin__image_size=[240, 160], twin__fast_image_size=[160, 100],
           twin__bubbles__n_frames=2, twin__bubbles__n_fast_frames=12)
    bubbles._VIEW_CACHE.clear()
    bubbles.set_view_cache(None)
    video = ensure_fast(p, tmp_path).video
    img, lab = video.render(7)
    assert len(list((tmp_path / "views").glob("foilview_*"))) == 1
    _renders_in_a_fresh_worker_without_tracing(video, 7, img, lab, monkeypatch)
    bubbles.set_view_cache(None)
