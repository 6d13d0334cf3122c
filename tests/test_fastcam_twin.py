"""The fast-camera twin: synchronised with the stereo twin, flicker drops, truth identities."""
import numpy as np
import pandas as pd
import pytest

from cavilib.errors import InputError
from cavilib.params import load
from cavilib.segment import regionprops_table
from cavilib.synth.bubbles import bubble_world, states_at, stereo_video
from cavilib.synth.fastcam import (FastVideo, ensure_fast, fast_truth, flicker_schedule,
                                   n_fast_frames)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    p = load("params/ci.yaml", twin__bubbles__n_frames=4, twin__bubbles__n_fast_frames=40,
             twin__image_size=[320, 200], twin__fast_image_size=[160, 100])
    twin_dir = tmp_path_factory.mktemp("twin")
    return p, ensure_fast(p, twin_dir), twin_dir


def test_fast_frame_10k_is_stereo_frame_k(tiny):
    p, tw, twin_dir = tiny
    cam1, cam2 = stereo_video(p, tw.world)
    assert p.bubbles.stereo_every == 10 and n_fast_frames(p) == 40
    for k in range(4):
        j = 10 * k
        assert tw.video.time_s(j) == pytest.approx(cam1.time_s(k), abs=1e-12)
        a = states_at(tw.world, tw.video.time_s(j))
        b = states_at(cam1.world, cam1.time_s(k))
        pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True),
                                      rtol=1e-9)
        # the truth table holds exactly the bubbles alive then (single and free)
        t = tw.truth[tw.truth["frame"] == j]
        alive = set(a.loc[a["kind"].isin(["single", "free"]), "bubble_id"])
        assert set(t["bubble_id"]) == alive and len(alive) > 5


def test_frames_deterministic_and_lazy(tiny):
    p, tw, twin_dir = tiny
    a, b = tw.video[7], tw.video[7]
    assert a.dtype == np.uint8 and a.shape == (100, 160) and np.array_equal(a, b)
    assert not np.array_equal(tw.video[7], tw.video[8])
    assert not list((twin_dir / "fast").glob("*.png"))     # no frames on disk
    assert len(list(tw.video.chunks(16))) == 3


def test_flicker_drops_detections_and_truth_keeps_identity(tiny):
    p, tw, _ = tiny
    fl = flicker_schedule(tw.world, n_frames=40, fps=p.bubbles.fps, seed=p.seed, rate=0.05)
    assert len(fl) > 10
    runs = fl.groupby("bubble_id")["frame"].apply(lambda f: np.diff(np.sort(f.to_numpy())))
    video = FastVideo(p, tw.world, n_frames=40, flicker=fl)
    truth = fast_truth(tw.world, video)
    hid = truth[truth["hidden"] & truth["in_image"] & (truth["area_px"] > 30)
                & (truth["kind"] == "single")]
    assert len(hid) >= 3
    checked = 0
    for row in hid.head(6).itertuples():
        lab = video.truth_labels(row.frame)
        assert not np.any(lab == row.bubble_id + 1)          # dropped in this frame
        nxt = truth[(truth["bubble_id"] == row.bubble_id) & ~truth["hidden"]
                    & truth["in_image"]]
        assert len(nxt)                                       # ... but the identity lives on
        other = int(nxt.iloc[np.argmin(np.abs(nxt["frame"] - row.frame))]["frame"])
        if np.any(video.truth_labels(other) == row.bubble_id + 1):
            checked += 1
    assert checked >= 2
    # flickers last 1-3 frames (overlapping events of one bubble chain into longer runs)
    lengths = fl.assign(g=fl.groupby("bubble_id")["frame"].diff().ne(1).cumsum()) \
        .groupby("g").size()
    assert lengths.min() >= 1 and (lengths <= 3).mean() >= 0.8 and lengths.median() <= 3


def test_truth_centroids_and_areas_match_rendered_footprints(tiny):
    p, tw, _ = tiny
    for j in (3, 25):
        _, lab = tw.video.render(j)
        rp = regionprops_table(np.where(lab > 0, lab, 0)).assign(bubble_id=lambda d: d.label - 1)
        t = tw.truth[(tw.truth["frame"] == j) & tw.truth["visible"]
                     & (tw.truth["kind"] == "single") & (tw.truth["area_px"] > 20)]
        m = rp.merge(t, on="bubble_id", suffixes=("", "_t"))
        m = m[~m["touches_border"]]
        assert len(m) >= 3
        d = np.hypot(m["x_px"] - m["x_px_t"], m["y_px"] - m["y_px_t"])
        assert np.median(d) < 0.5
        assert np.median(np.abs(m["area_px"] / m["area_px_t"] - 1)) < 0.1
    # identities: one row per (frame, bubble), ids from the world
    assert not tw.truth.duplicated(["frame", "bubble_id"]).any()
    assert set(tw.truth["bubble_id"]) <= set(tw.world.bubbles["bubble_id"])


def test_cached_part_is_reused(tiny, tmp_path):
    p, tw, twin_dir = tiny
    again = ensure_fast(p, twin_dir)
    pd.testing.assert_frame_equal(again.truth, tw.truth)
    assert np.array_equal(again.video[5], tw.video[5])


def test_bad_frame_index(tiny):
    _, tw, _ = tiny
    with pytest.raises(IndexError):
        tw.video.render(40)
    with pytest.raises(InputError, match="integer"):
        tw.video["3"]


def test_free_spheres_found_by_the_coarse_pass_are_every_sample_the_rays_hit():
    """The renderer finds a free bubble's samples by a coarse closest-approach pass and then
    the exact ray-sphere test near them: its labels are those of the exact test on every
    supersampled ray of the view (through the bulged window), sphere by sphere."""
    from cavilib.synth import bubbles as B
    p = load("params/ci.yaml", twin__bubbles__n_frames=8, twin__image_size=[320, 200],
             twin__bubbles__free_fraction=0.5)
    v1, _ = stereo_video(p)
    world = v1.world
    view = B.foil_view(v1.camera, v1.window, world.pose, v1.ss, chord_mm=world.chord_mm,
                       t=world.t)
    o = np.asarray(view.table.origin, np.float64)
    d = np.asarray(view.table.direction, np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    n_hit = 0
    for i in range(len(v1)):
        st = B._states(world, v1.time_s(i))
        sel = np.flatnonzero(st["kind"] == B.KIND_FREE)
        free = {c: v[sel] for c, v in st.items()}
        lab = np.zeros(view.s_mm.shape, np.int32)
        B._render_free(world, free, view, view.background.copy(), lab, [])
        exact = np.zeros_like(lab)
        for j in range(sel.size):                    # float64, every ray of the view
            x_c = free["x_c"][j]
            nb = B._body_normal(x_c, t=world.t, chord_mm=world.chord_mm)
            zb = float(B.naca_section(x_c, t=world.t, chord_mm=world.chord_mm))
            cb = np.array([free["x_mm"][j], free["y_mm"][j], zb]) + nb * (
                free["z_off_mm"][j] + free["R_mm"][j])
            c = world.pose.matrix @ cb + world.pose.offset_mm
            oc = o - c
            w = oc - np.sum(oc * d, axis=-1)[..., None] * d
            exact[np.sum(w * w, axis=-1) < free["R_mm"][j] ** 2] = -(free["bubble_id"][j] + 1)
        n_hit += int((exact != 0).sum())
        # float32 against float64: at most a sample or two on a limb may differ
        assert (lab != exact).sum() <= 2 + 0.002 * (exact != 0).sum()
    assert n_hit > 500                                # the frames do hold free bubbles
