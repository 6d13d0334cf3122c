"""The twin's fast camera (§2, §3.5.2): 11 000 fps, ten frames per stereo frame.

The fast camera of the rig (``twin_rig(params).fast``) films the bubble world of
:mod:`cavilib.synth.bubbles` through the condition's (bulged) window: fast frame ``j`` is at
``t = j / bubbles.fps``, so stereo frame ``k`` (``t = k / stereo_fps``) is fast frame
``bubbles.stereo_every * k``, the same instant and the same bubbles.

Realism beyond the world's own (dense bubbles overlap and coalesce in the image, free bubbles
off the wall, bubbles entering and leaving the field): a **strobe flicker** makes a bubble's
reflection vanish for 1–3 frames at random (``dropout_rate`` events per bubble and frame), so a
tracker must bridge missed detections (§3.5.2). The flicker is drawn once per condition
(``default_rng([seed, tag('fast-flicker')])``); a frame hides its flickering bubbles by
rendering a view of the world in which those bubbles are not alive at that instant.

Ground truth (:func:`fast_truth`) keeps every bubble's identity: one row per fast frame and
bubble alive, with the true footprint centre projected into the fast image through the window
(``x_px``, ``y_px``), the footprint's area on the surface (``area_mm2``) and in the image
(``area_px``, from the local Jacobian of the surface -> image map), ``x_c``, and flags
``in_image``, ``hidden`` (flicker) and ``visible``.

The video is lazy (:class:`FastVideo`): nothing but the truth table and the flicker schedule is
written to ``twin/fast/``.
"""
from __future__ import annotations

import copy
import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..foil import naca_section
from ..io import read_table, write_json, write_table
from ..optics import project_through_window
from .bubbles import (_VIEW_DISK, KIND_FREE, KIND_SINGLE, BubbleWorld, _body_normal,
                      bubble_world, render_frame, set_view_cache, states_at)
from ._timing import twin_time
from .cache import condition_window, is_current, mark_current, twin_key, twin_rig

__all__ = ["FastVideo", "FastTwin", "flicker_schedule", "fast_truth", "ensure_fast",
           "n_fast_frames", "stereo_cavities_standin", "DROPOUT_RATE", "TRUTH_COLUMNS"]

log = logging.getLogger(__name__)

#: flicker events per bubble and fast frame (twin constant, not in the paper)
DROPOUT_RATE = 0.012
#: flicker lengths [frames], drawn uniformly
DROPOUT_FRAMES = (1, 3)

TRUTH_COLUMNS = ["frame", "t_s", "bubble_id", "kind", "x_px", "y_px", "area_px", "area_mm2",
                 "x_c", "x_mm", "y_mm", "ax_px", "ay_px", "bx_px", "by_px", "in_image", "hidden",
                 "visible"]


def _tag(name: str) -> int:
    return int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)


def n_fast_frames(params) -> int:
    """Fast frames of the twin video: ``twin.bubbles.n_fast_frames`` or 10 x the stereo frames."""
    tb = params.twin.bubbles
    return int(tb.n_fast_frames or params.bubbles.stereo_every * tb.n_frames)


def flicker_schedule(world: BubbleWorld, *, n_frames: int, fps: float, seed: int,
                     rate: float = DROPOUT_RATE, lengths=DROPOUT_FRAMES) -> pd.DataFrame:
    """The (frame, bubble_id) pairs in which a bubble's reflection vanishes.

    Every bubble alive in a frame starts a flicker there with probability ``rate``; it lasts
    ``U{lengths}`` frames (clipped to the bubble's life).

    Returns
    -------
    DataFrame with ``frame``, ``bubble_id`` (sorted, unique).
    """
    A = world._arrays
    t0, n = A["t0"], A["n"]
    dt = float(world.path["t_s"].iloc[1] - world.path["t_s"].iloc[0]) if len(world.path) > 1 \
        else 1.0 / fps
    first = np.maximum(np.ceil(t0 * fps - 1e-9), 0).astype(np.int64)
    last = np.minimum(np.floor((t0 + (n - 1) * dt) * fps + 1e-9), n_frames - 1).astype(np.int64)
    ok = last >= first
    ids, first, last = A["id"][ok], first[ok], last[ok]
    cnt = last - first + 1
    rows_b = np.repeat(ids, cnt)
    rows_f = np.repeat(first, cnt) + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    rng = np.random.default_rng([seed, _tag("fast-flicker")])
    start = rng.random(rows_f.size) < rate
    length = rng.integers(lengths[0], lengths[1] + 1, rows_f.size)
    sb, sf, sl = rows_b[start], rows_f[start], length[start]
    hb = np.repeat(sb, sl)
    hf = np.repeat(sf, sl) + (np.arange(sl.sum()) - np.repeat(np.cumsum(sl) - sl, sl))
    end_of = dict(zip(ids, last))
    keep = hf <= np.array([end_of[b] for b in hb], dtype=np.int64) if hb.size else np.zeros(0, bool)
    out = pd.DataFrame({"frame": hf[keep], "bubble_id": hb[keep]}).drop_duplicates()
    return out.sort_values(["frame", "bubble_id"]).reset_index(drop=True)


def _hidden_world(world: BubbleWorld, ids) -> BubbleWorld:
    """A shallow view of ``world`` in which bubbles ``ids`` are alive nowhere (a flicker).

    The world's per-bubble path length is set to 0 for those bubbles, so
    :func:`cavilib.synth.bubbles.states_at` (and thus :func:`render_frame`) skips them; the
    tables are shared, not copied.
    """
    w = copy.copy(world)
    arr = dict(world._arrays)
    n = arr["n"].copy()
    n[np.searchsorted(arr["id"], np.asarray(ids, np.int64))] = 0
    arr["n"] = n
    object.__setattr__(w, "_arrays", arr)
    return w


class FastVideo:
    """The fast camera's lazy, deterministic bubble video (a FrameSource-like object).

    ``len(video)`` frames; ``video[i]`` renders frame i at ``t = i / fps`` with
    ``default_rng([seed, tag('bubbles-fast-frames'), 2, i])``, the flickering bubbles of that
    frame left out; ``video.render(i)`` gives ``(image, truth_labels)``.
    """

    cam_index = 2

    def __init__(self, params, world: BubbleWorld, *, n_frames: int, flicker: pd.DataFrame):
        rig = twin_rig(params)
        self.params = params
        self.world = world
        self.camera = rig.fast
        self.window = condition_window(params, rig)
        self.fps = float(params.bubbles.fps)
        self.n = int(n_frames)
        self.ss = int(params.twin.supersample)
        self._tag = _tag("bubbles-fast-frames")
        fl = flicker[flicker["frame"] < self.n]
        self.hidden = {int(f): tuple(int(b) for b in g["bubble_id"])
                       for f, g in fl.groupby("frame")}
        # the on-disk cache of foil views (set_view_cache, by ensure_fast): a copy unpickled in
        # a worker process reads the fast camera's view memory-mapped from there instead of
        # tracing its rays again
        self.view_dir = _VIEW_DISK["dir"]

    def __len__(self) -> int:
        return self.n

    def time_s(self, i: int) -> float:
        """Time of frame i [s]."""
        return int(i) / self.fps

    def name(self, i: int) -> str:
        return f"twin:fast/{self.camera.name}[{int(i)}]"

    @twin_time
    def render(self, i: int):
        """(image uint8, truth_labels int32) of fast frame i."""
        i = int(i)
        if not 0 <= i < self.n:
            raise IndexError(f"fast frame {i} outside 0..{self.n - 1}")
        hid = self.hidden.get(i)
        world = _hidden_world(self.world, hid) if hid else self.world
        rng = np.random.default_rng([self.params.seed, self._tag, self.cam_index, i])
        return render_frame(world, self.time_s(i), self.camera, self.window, rng=rng, ss=self.ss)

    def __getitem__(self, i: int) -> np.ndarray:
        if isinstance(i, (np.integer,)):
            i = int(i)
        if not isinstance(i, int):
            raise InputError(f"fast video frames are indexed by an integer, got {i!r}")
        if i < 0:
            i += self.n
        return self.render(i)[0]

    def truth_labels(self, i: int) -> np.ndarray:
        return self.render(i)[1]

    def chunks(self, size: int = 64, *, start: int = 0, stop: int | None = None):
        """Yield (first index, (n, rows, cols) stack) blocks of consecutive frames."""
        from ..io import frame_chunks
        return frame_chunks(self, size, start=start, stop=stop)

    def __getstate__(self):       # the world's caches stay behind; tables travel
        return self.__dict__

    def __setstate__(self, state):
        self.__dict__.update(state)
        if self.__dict__.get("view_dir") is not None and _VIEW_DISK["dir"] is None:
            set_view_cache(self.view_dir)


def _surface_points(st: pd.DataFrame, world: BubbleWorld, ds_mm: float = 0.0,
                    dy_mm: float = 0.0) -> np.ndarray:
    """World points of the footprint centres (offset ds along the chord, dy along the span);
    free bubbles at their sphere centre off the wall."""
    chord, t = world.chord_mm, world.t
    x_c = st["x_c"].to_numpy(float) + ds_mm / chord
    y = st["y_mm"].to_numpy(float) + dy_mm
    z = naca_section(x_c, t=t, chord_mm=chord)
    body = np.column_stack([x_c * chord, y, z])
    off = (st["z_off_mm"].to_numpy(float) + np.where(st["kind"].to_numpy() == KIND_FREE,
                                                     st["R_mm"].to_numpy(float), 0.0))
    body = body + _body_normal(x_c, t=t, chord_mm=chord) * off[:, None]
    return world.pose.apply(body)


def fast_truth(world: BubbleWorld, video: FastVideo) -> pd.DataFrame:
    """The truth table of the fast video (one row per frame and bubble alive).

    Columns :data:`TRUTH_COLUMNS`: ``frame``, ``t_s`` [s], ``bubble_id``, ``kind``, ``x_px``,
    ``y_px`` (true footprint centre in the fast image [px]), ``area_px`` (true footprint area in
    the image [px]: ``area_mm2`` times the local area magnification), ``area_mm2`` (true area on
    the surface [mm2]; 0 for free bubbles), ``x_c``, ``x_mm``, ``y_mm`` (body coordinates of the
    centre [mm]), ``ax_px, ay_px`` and ``bx_px, by_px`` (image vectors of the footprint's
    chordwise and spanwise semi-axes, enlarged by its boundary harmonics: the footprint lies
    inside the image ellipse they span; a free bubble's sphere radius for free bubbles [px]),
    ``in_image``, ``hidden`` (flicker) and ``visible`` (in the image, not hidden, at least one
    pixel).
    """
    parts = []
    for j in range(len(video)):       # a loop over frames; the states are vectorised
        st = states_at(world, video.time_s(j))
        st = st[st["kind"].isin([KIND_SINGLE, KIND_FREE])]
        if len(st):
            parts.append(st.assign(frame=j, t_s=video.time_s(j)))
    if not parts:
        return pd.DataFrame(columns=TRUTH_COLUMNS)
    st = pd.concat(parts, ignore_index=True)
    cam, win = video.camera, video.window
    h = 0.25
    P = np.vstack([_surface_points(st, world), _surface_points(st, world, ds_mm=h),
                   _surface_points(st, world, dy_mm=h)])
    px = project_through_window(P, cam, win).reshape(3, len(st), 2)
    c, ex, ey = px[0], (px[1] - px[0]) / h, (px[2] - px[0]) / h
    # ds along x_c * chord is not arc length: scale by the surface's arc-length element
    slope = (naca_section(np.clip(st["x_c"].to_numpy(float) + 1e-5, 0, 1))
             - naca_section(np.clip(st["x_c"].to_numpy(float) - 1e-5, 0, 1))) / (2e-5 * 200.0)
    arc = np.sqrt(1.0 + slope ** 2)
    jac = np.abs(ex[:, 0] * ey[:, 1] - ex[:, 1] * ey[:, 0]) / arc
    area_px = st["area_mm2"].to_numpy(float) * jac
    # the footprint's semi-axes in the image (chordwise: along the arc; spanwise), enlarged by
    # the largest boundary harmonic excursion; a free bubble's silhouette is its sphere
    shape = world.bubbles.set_index("bubble_id").loc[st["bubble_id"].to_numpy(),
                                                     ["c2", "c3", "c4"]].abs().sum(axis=1)
    rho = 1.0 + shape.to_numpy(float)
    free = st["kind"].to_numpy() == KIND_FREE
    a_mm = np.where(free, st["R_mm"].to_numpy(float), st["a_mm"].to_numpy(float) * rho)
    b_mm = np.where(free, st["R_mm"].to_numpy(float), st["b_mm"].to_numpy(float) * rho)
    ax = ex / arc[:, None] * a_mm[:, None]
    bx = ey * b_mm[:, None]
    w, hgt = cam.image_size
    R_px = np.sqrt(np.maximum(area_px, 0) / np.pi)
    in_img = (c[:, 0] >= -0.5 - R_px) & (c[:, 0] <= w - 0.5 + R_px) & \
             (c[:, 1] >= -0.5 - R_px) & (c[:, 1] <= hgt - 0.5 + R_px)
    hidden = np.zeros(len(st), bool)
    if video.hidden:
        hid = pd.DataFrame([(f, b) for f, bs in video.hidden.items() for b in bs],
                           columns=["frame", "bubble_id"]).assign(_h=True)
        hidden = st[["frame", "bubble_id"]].merge(hid, how="left", on=["frame", "bubble_id"])[
            "_h"].fillna(False).to_numpy(bool)
    out = pd.DataFrame({
        "frame": st["frame"].to_numpy(np.int64), "t_s": st["t_s"].to_numpy(float),
        "bubble_id": st["bubble_id"].to_numpy(np.int64), "kind": st["kind"].astype(str).to_numpy(),
        "x_px": c[:, 0], "y_px": c[:, 1], "area_px": area_px,
        "area_mm2": st["area_mm2"].to_numpy(float), "x_c": st["x_c"].to_numpy(float),
        "x_mm": st["x_mm"].to_numpy(float), "y_mm": st["y_mm"].to_numpy(float),
        "ax_px": ax[:, 0], "ay_px": ax[:, 1], "bx_px": bx[:, 0], "by_px": bx[:, 1],
        "in_image": in_img, "hidden": hidden})
    out["visible"] = out["in_image"] & ~out["hidden"] & ((out["area_px"] >= 1.0)
                                                        | (out["kind"] == KIND_FREE))
    return out.sort_values(["frame", "bubble_id"]).reset_index(drop=True)


@dataclass(frozen=True, eq=False)
class FastTwin:
    """The fast-camera twin: the lazy video, its truth table and flicker schedule."""

    video: FastVideo
    truth: pd.DataFrame
    flicker: pd.DataFrame
    world: BubbleWorld
    files: dict


@twin_time
def ensure_fast(params, twin_dir) -> FastTwin:
    """The twin part ``fast``: writes ``twin/fast/truth.parquet`` and ``flicker.parquet``
    (small tables; the frames are rendered on demand by :class:`FastVideo`)."""
    folder = Path(twin_dir) / "fast"
    set_view_cache(Path(twin_dir) / "views")     # the fast camera's view, traced once per run
    d = params.to_dict()
    key = twin_key(params, "fast", d["bubbles"]["fps"], d["bubbles"]["stereo_every"],
                   d["stereo_fps"], d["aero"], d["rp"], d["foil"]["surface"], DROPOUT_RATE,
                   DROPOUT_FRAMES, twin_rig(params).fast.to_dict(), TRUTH_COLUMNS)
    world = bubble_world(params, twin_dir=twin_dir)
    n = n_fast_frames(params)
    files = {"truth": folder / "truth.parquet", "flicker": folder / "flicker.parquet"}
    if is_current(folder, key):
        try:
            flicker = read_table(files["flicker"])
            truth = read_table(files["truth"])
            return FastTwin(FastVideo(params, world, n_frames=n, flicker=flicker), truth,
                            flicker, world, files)
        except Exception:  # noqa: BLE001 - a damaged cache is rebuilt
            pass
    flicker = flicker_schedule(world, n_frames=n, fps=params.bubbles.fps, seed=params.seed)
    video = FastVideo(params, world, n_frames=n, flicker=flicker)
    truth = fast_truth(world, video)
    write_table(files["flicker"], flicker)
    write_table(files["truth"], truth)
    write_json(folder / "truth.json", {"n_frames": n, "fps": params.bubbles.fps,
                                       "stereo_every": params.bubbles.stereo_every,
                                       "dropout_rate": DROPOUT_RATE,
                                       "dropout_frames": list(DROPOUT_FRAMES),
                                       "camera": video.camera.to_dict()})
    mark_current(folder, key)
    log.info("fast twin: %d frames, %d truth rows, %d flicker rows", n, len(truth), len(flicker))
    return FastTwin(video, truth, flicker, world, files)


def _merge_touching(st: pd.DataFrame, gap_mm: float) -> pd.DataFrame:
    """Footprints of one instant that touch (axis-aligned ellipse extents along the line of
    centres plus ``gap_mm``) merged into one row: summed area, area-weighted centre."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree
    xy = np.column_stack([st["x_c"].to_numpy(float) * 200.0, st["y_mm"].to_numpy(float),
                          st["frame"].to_numpy(float) * 1e6])
    a, b = st["a_mm"].to_numpy(float), st["b_mm"].to_numpy(float)
    pairs = cKDTree(xy).query_pairs(2 * float(max(a.max(), b.max())) + gap_mm,
                                    output_type="ndarray")
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        dv = xy[j, :2] - xy[i, :2]
        d = np.linalg.norm(dv, axis=1)
        u = dv / np.maximum(d, 1e-9)[:, None]
        h = lambda k: np.hypot(a[k] * u[:, 0], b[k] * u[:, 1])
        pairs = pairs[d < h(i) + h(j) + gap_mm]
    n = len(st)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) \
        if len(pairs) else coo_matrix((n, n))
    _, comp = connected_components(g, directed=False)
    st = st.assign(_c=comp, _w=st["area_mm2"].to_numpy(float))
    big = st.sort_values("_w", ascending=False).groupby("_c").head(1).set_index("_c")
    agg = st.assign(**{f"_{c}": st[c] * st["_w"] for c in ("x_c", "y_mm", "z_off_mm")}) \
        .groupby("_c").agg(area_mm2=("_w", "sum"), _x_c=("_x_c", "sum"), _y_mm=("_y_mm", "sum"),
                           _z_off_mm=("_z_off_mm", "sum"))
    out = big.copy()
    out["area_mm2"] = agg["area_mm2"]
    for c in ("x_c", "y_mm", "z_off_mm"):
        out[c] = agg[f"_{c}"] / agg["area_mm2"]
    return out.reset_index(drop=True).drop(columns="_w").sort_values(["frame", "bubble_id"]) \
        .reset_index(drop=True)


def stereo_cavities_standin(params, world: BubbleWorld | None = None, *, twin_dir=None,
                            area_noise: float = 0.05, position_noise_mm: float = 0.15,
                            miss_fraction: float = 0.1, merge_gap_mm: float = 0.5) -> pd.DataFrame:
    """A stand-in for stage 04's ``cavities.parquet`` built from the truth (tests only).

    One row per wall bubble alive at each stereo frame ``k`` (``t = k / stereo_fps``) whose
    footprint lies on the measured surface grid, with the stage-04 columns ``frame``,
    ``cavity``, ``x_c``, ``area_mm2``, ``centroid_x_mm/_y_mm/_z_mm`` (world frame) and
    ``matched``; areas carry a relative error ``N(0, area_noise)``, centroids
    ``N(0, position_noise_mm)`` and a share ``miss_fraction`` is unmatched, like a stereo
    measurement. Footprints that touch on the surface (within ``merge_gap_mm``) come out as one
    cavity (summed area, area-weighted centroid; ``bubble_id`` of the largest), as a stereo
    segmentation sees them. It lets stage 05 be tested without running notebooks 01-04.
    """
    world = world or bubble_world(params, twin_dir=twin_dir)
    rng = np.random.default_rng([params.seed, _tag("fast-standin")])
    x_lo, x_hi = params.foil.surface.x_range_c
    y_lo, y_hi = params.foil.surface.y_range_mm
    parts = []
    for k in range(params.twin.bubbles.n_frames):
        st = states_at(world, k / params.stereo_fps)
        st = st[(st["kind"] == KIND_SINGLE) & (st["area_mm2"] > 0.5) & st["x_c"].between(x_lo, x_hi)
                & st["y_mm"].between(y_lo, y_hi)]
        if len(st):
            parts.append(st.assign(frame=k))
    st = pd.concat(parts, ignore_index=True)
    st = _merge_touching(st, merge_gap_mm)
    P = _surface_points(st, world) + rng.normal(0.0, position_noise_mm, (len(st), 3))
    out = pd.DataFrame({
        "frame": st["frame"].to_numpy(np.int64),
        "cavity": st.groupby("frame").cumcount().to_numpy(np.int64),
        "x_c": st["x_c"].to_numpy(float) + P[:, 0] * 0.0,
        "area_mm2": st["area_mm2"].to_numpy(float) * (1 + area_noise * rng.standard_normal(len(st))),
        "centroid_x_mm": P[:, 0], "centroid_y_mm": P[:, 1], "centroid_z_mm": P[:, 2],
        "matched": rng.random(len(st)) >= miss_fraction, "bubble_id": st["bubble_id"].to_numpy()})
    return out
