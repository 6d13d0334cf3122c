"""Cavities on the foil: one stereo frame's measurement and the run's statistics (§3.5.1, §4.1).

Per corrected stereo frame (:func:`measure_frame`): the segmented objects of each view are
filtered (z-score + RANSAC + shape + border, :func:`cavilib.segment.filter_objects`), the single
cavities matched between the views by their centroids (epipolar constraint + camera-to-camera
homography, :func:`cavilib.matching.match_points`), the flagged objects that are stereo-matched
cavitation on the foil rescued (:func:`cavilib.silhouette.rescue_flagged`), and the areas
measured by shape-by-silhouette on the foil surface (:func:`cavilib.silhouette.cavity_areas`),
against one sub-pixel edge placed from both views' margins when the segmenter gives them.

Over a run (:func:`summarise`): the kinds, the chordwise distribution of the single cavities,
the occupancy's I_ca/T_ca, extent and collapse region, the foil area of one pixel (Table 3)
and the filter and matching counts, as a :class:`CavitiesSummary`.

Two populations: per-cavity statistics (chordwise distribution, area error) use
``kind == 'cavity' and not touches_border`` (:func:`single_cavities`); the occupancy, I_ca/T_ca,
the extent and the collapse region use every kept row.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from . import stats
from .dewarp import undistort_dewarp_map
from .errors import InputError
from .matching import match_points
from .optics import fundamental_matrix, triangulate
from .segment import consistent_margin, filter_objects, sample_margin
from .silhouette import (SurfaceProjection, cavity_areas, foil_mask, joint_edge_labels,
                         object_columns, point_cavity_index, rescue_flagged,
                         resolution_element_mm2, stereo_objects, surface_projection)
from .summary import Summary

__all__ = ["StereoGeometry", "stereo_geometry", "FrameOptions", "measure_frame", "filter_counts", "single_cavities",
           "surface_normals", "wall_heights_mm", "drop_off_wall",
           "CavitiesSummary", "summarise", "distributions", "global_values",
           "condition_distributions", "figure_name", "paper_marks", "PAPER_GLOBAL",
           "FILTER_REASONS"]

log = logging.getLogger(__name__)

#: the filter's flags counted in the reports (``n_rescued``: kept as cavitation on the foil)
FILTER_REASONS = ("border", "elongated", "area", "zscore", "ransac", "n_rescued")


@dataclass(frozen=True, eq=False)
class StereoGeometry:
    """What every frame of a calibrated stereo rig reuses (:func:`stereo_geometry`).

    Attributes
    ----------
    maps : (RemapMaps, RemapMaps)
        Undistort + dewarp remap maps of each camera.
    projections : (SurfaceProjection, SurfaceProjection)
        The surface projected into each corrected view.
    point_projection : SurfaceProjection
        The N points as a 1 x N "image": per-point labels sampled at sub-pixel positions go
        through the silhouette functions unchanged (identity projection).
    foil_masks : (ndarray, ndarray)
        Per view, the pixels inside the projected grid (:func:`cavilib.silhouette.foil_mask`).
    F, H12 : (3, 3) ndarray
        Fundamental matrix and camera-to-camera homography of the ideal pixels.
    """

    maps: tuple
    projections: tuple
    point_projection: SurfaceProjection
    foil_masks: tuple
    F: np.ndarray
    H12: np.ndarray


def stereo_geometry(cam1, cam2, *, H=None, H12, points_mm, grid_shape) -> StereoGeometry:
    """Build the per-rig geometry of :func:`measure_frame` once.

    Parameters
    ----------
    cam1, cam2 : Camera
        The calibrated cameras.
    H : (H1, H2) or None
        Vacuum homographies (m = H m') of each camera, None for none.
    H12 : (3, 3) ndarray
        Camera-to-camera homography of the ideal pixels (stage 02).
    points_mm : (N, 3) ndarray
        The surface grid's points in the calibration frame [mm].
    grid_shape : (int, int)
        (rows, cols) of the grid.

    Returns
    -------
    StereoGeometry
    """
    H1, H2 = (None, None) if H is None else H
    pts = np.asarray(points_mm, float)
    proj = (surface_projection(pts, cam1), surface_projection(pts, cam2))
    n = len(pts)
    point_proj = SurfaceProjection(px=np.zeros((n, 2)), flat_index=np.arange(n, dtype=np.int64),
                                   image_shape=(1, n), name="points")
    grid = tuple(grid_shape)
    masks = tuple(foil_mask(pr.px, grid_shape=grid, image_shape=pr.image_shape) for pr in proj)
    return StereoGeometry((undistort_dewarp_map(cam1, H1), undistort_dewarp_map(cam2, H2)), proj,
                          point_proj, masks, fundamental_matrix(cam1, cam2),
                          np.asarray(H12, float))


@dataclass(frozen=True)
class FrameOptions:
    """The keywords of :func:`measure_frame` (the ``cavities`` params: filter, matching, edges;
    the defaults are those of the params).

    Attributes
    ----------
    z_max, ransac, drop_border, max_elongation, ransac_tol
        :func:`cavilib.segment.filter_objects` options.
    rescue : bool
        Keep flagged objects that are stereo-matched and on the foil.
    min_surface_fraction, min_shared_points, min_shared_fraction
        :func:`cavilib.silhouette.rescue_flagged` thresholds.
    epipolar_tol_px, homography_tol_px : float
        :func:`cavilib.matching.match_points` tolerances [px].
    subpixel_edges : bool
        Test the surface points against the sub-pixel edge (when the segmenter gives margins).
    edge_join : {"mean", "intersection"}
        :func:`cavilib.silhouette.joint_edge_labels` rule.
    """

    z_max: float = 3.0
    ransac: bool = True
    drop_border: bool = True
    max_elongation: float = 4.0
    ransac_tol: float = 0.6
    rescue: bool = True
    min_surface_fraction: float = 0.6
    min_shared_points: int = 8
    min_shared_fraction: float = 0.5
    epipolar_tol_px: float = 2.0
    homography_tol_px: float = 40.0
    subpixel_edges: bool = True
    edge_join: str = "mean"


def filter_counts(removed: pd.DataFrame, n_rescued: int = 0) -> dict:
    """Counts of the filter flags of one view: each of :data:`FILTER_REASONS`, ``n_flagged``
    objects flagged, ``n_rescued`` of them kept as stereo-matched cavitation on the foil,
    ``n_removed`` the rest (non-cavity objects)."""
    out = {r: 0 for r in FILTER_REASONS}
    for reason in removed.get("reason", pd.Series(dtype=str)):
        for r in str(reason).split("+"):
            if r in out:
                out[r] += 1
    out["n_flagged"] = int(len(removed))
    out["n_rescued"] = int(n_rescued)
    out["n_removed"] = int(len(removed)) - int(n_rescued)
    return out


def measure_frame(labels, props, margins, *, geometry: StereoGeometry, surface: dict,
                  options: FrameOptions, seeds, frame: int = 0) -> dict:
    """Measure the cavities of one corrected stereo frame on the foil surface.

    Parameters
    ----------
    labels : (label image 1, label image 2)
        Every segmented object of each corrected view, (rows, cols) int, 0 = background.
    props : (DataFrame 1, DataFrame 2)
        :func:`cavilib.segment.regionprops_table` of each view (``touches_border`` set).
    margins : (margin 1, margin 2) or (None, None)
        The segmenter's raw sub-pixel edge margins.
    geometry : StereoGeometry
        :func:`stereo_geometry` of the rig and the surface.
    surface : dict
        ``points_mm`` (N, 3), ``area_mm2`` (N,), ``x_c`` (N,) of the stage-03 grid.
    options : FrameOptions
    seeds : (seed 1, seed 2)
        RANSAC seeds of the two views' filters.
    frame : int
        Frame number written in the table.

    Returns
    -------
    dict ``cavities`` (one row per matched cavity: :data:`cavilib.silhouette.CAVITY_COLUMNS`,
    ``frame``, ``area1_px``, ``area2_px``, ``kind``, ``touches_border``), ``point_cavity``
    ((N,) cavity index of each point, -1 none), ``labels`` (the kept objects renumbered),
    ``objects``, ``pairs``, ``kept``, ``flagged`` and ``report`` (counts, filter reasons,
    matching).
    """
    o, g = options, geometry
    projections, point_projection = g.projections, g.point_projection
    kept, flagged = [], []
    for pr, seed in zip(props, seeds):
        k, r = filter_objects(pr, z_max=o.z_max, ransac=o.ransac, drop_border=o.drop_border,
                              max_elongation=o.max_elongation, ransac_tol=o.ransac_tol, seed=seed)
        kept.append(k.sort_values("label").reset_index(drop=True))
        flagged.append(r.sort_values("label").reset_index(drop=True))
    k1, k2 = kept
    idx, mrep = match_points(k1[["x_px", "y_px"]].to_numpy(float),
                             k2[["x_px", "y_px"]].to_numpy(float), F=g.F, H=g.H12,
                             epipolar_tol_px=o.epipolar_tol_px,
                             homography_tol_px=o.homography_tol_px)
    idx = np.asarray(idx, np.int64).reshape(-1, 2)
    # flagged objects that are stereo-matched cavitation on the foil are kept
    resc, rpairs = ([np.zeros(0, np.int64)] * 2, np.zeros((0, 2), np.int64))
    if o.rescue:
        resc, rpairs = rescue_flagged(
            labels, [d["label"].to_numpy(np.int64) for d in kept],
            [d["label"].to_numpy(np.int64) for d in flagged], idx,
            flat_index=[pr.flat_index for pr in projections],
            visible=projections[0].in_image & projections[1].in_image, foil_masks=g.foil_masks,
            min_surface_fraction=o.min_surface_fraction, min_shared_points=o.min_shared_points,
            min_shared_fraction=o.min_shared_fraction)
    objs, (lab1, lab2), pairs = stereo_objects(labels, kept, flagged, idx, resc, rpairs,
                                               z_max=o.z_max)
    margins = [None if mg is None else consistent_margin(lab, mg)
               for lab, mg in zip((lab1, lab2), margins)]
    if o.subpixel_edges and margins[0] is not None:
        # each surface point against ONE sub-pixel edge placed from both views' margins
        # (silhouette.joint_edge_labels explains the bias it removes)
        (c1, m1), (c2, m2) = (sample_margin(lab, mg, pr.px)
                              for lab, mg, pr in zip((lab1, lab2), margins, projections))
        pl1, pl2 = joint_edge_labels(c1, m1, c2, m2, rule=o.edge_join)
        args = (pl1[None, :].astype(np.int32), pl2[None, :].astype(np.int32), pairs,
                point_projection, point_projection)
    else:
        args = (lab1, lab2, pairs, projections[0], projections[1])
    cav = cavity_areas(*args, surface["area_mm2"], surface["x_c"], surface["points_mm"])
    kpt = point_cavity_index(*args)
    cav.insert(0, "frame", int(frame))
    cav = object_columns(cav, objs)
    report = {"frame": int(frame), "n_segments": [int(labels[0].max()), int(labels[1].max())],
              "n_kept": [len(k1), len(k2)], "n_pairs": int(len(pairs)),
              "n_cavities": int(len(cav)),
              "filter": {n: filter_counts(f, len(r))
                         for n, f, r in zip(("cam1", "cam2"), flagged, resc)},
              "kinds": {"cavity": int(((cav["kind"] == "cavity") & ~cav["touches_border"]).sum()),
                        "agglomerate": int((cav["kind"] == "agglomerate").sum()),
                        "touches_border": int(cav["touches_border"].sum())},
              "n_rescued_pairs": int(len(rpairs)),
              "removed_epipolar": int(mrep["removed_epipolar"]),
              "removed_homography": int(mrep["removed_homography"])}
    return {"cavities": cav, "point_cavity": kpt, "labels": [lab1, lab2], "objects": objs,
            "pairs": pairs, "kept": kept, "flagged": flagged, "report": report}


def single_cavities(cavities: pd.DataFrame) -> pd.Series:
    """Rows for the per-cavity statistics: single cavities whose area is not cut by the image
    (``kind == 'cavity' and not touches_border``)."""
    if not len(cavities):
        return pd.Series(np.zeros(0, bool), index=cavities.index)
    return (cavities["kind"] == "cavity") & ~cavities["touches_border"].astype(bool)


# --------------------------------------------------------------------------------------------
# bubbles off the wall (the post-filter of stage 04)
# --------------------------------------------------------------------------------------------

def surface_normals(points_mm, grid_shape, towards) -> np.ndarray:
    """Unit normals of the stage-03 surface grid, oriented towards the point ``towards``.

    Parameters
    ----------
    points_mm : (N, 3) ndarray
        The grid's points [mm], ``N = rows * cols`` in row-major order.
    grid_shape : (rows, cols)
    towards : (3,) array
        A point on the measured side of the foil [mm] (the middle of the two camera centres).

    Returns
    -------
    (N, 3) ndarray
        Normals from the grid's central differences (one-sided at its edges).
    """
    g = np.asarray(points_mm, float).reshape(int(grid_shape[0]), int(grid_shape[1]), 3)
    n = np.cross(np.gradient(g, axis=0), np.gradient(g, axis=1)).reshape(-1, 3)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    side = np.sign(np.sum((np.asarray(towards, float) - g.reshape(-1, 3)) * n, axis=1))
    return n * np.where(side == 0, 1.0, side)[:, None]


def wall_heights_mm(cavities: pd.DataFrame, objects, *, cams, points_mm, normals,
                    tree=None) -> np.ndarray:
    """Height above the foil of each matched cavity's stereo centroid [mm].

    The pixel centroids of the two matched objects (``label1`` of ``objects[0]``, ``label2``
    of ``objects[1]``, in corrected = ideal pinhole images) are triangulated with the
    calibrated cameras' pinhole part (:func:`cavilib.optics.triangulate` without distortion:
    the images are undistorted and dewarped); the height is the distance
    of that point from the nearest surface point along the surface normal there (positive on
    the cameras' side). A cavity on the wall has a centroid within a fraction of its radius of
    the surface (a flat footprint: 0; a hemispherical cap: about 0.4 R); a bubble carried in the
    flow off the wall has its height.

    Parameters
    ----------
    cavities : DataFrame
        Rows with ``label1``, ``label2``.
    objects : (DataFrame 1, DataFrame 2)
        Per view the objects of :func:`measure_frame` (``objects``: row j is label j + 1, with
        its centroid ``x_px``, ``y_px`` from :func:`cavilib.segment.regionprops_table`).
    cams : (Camera, Camera)
    points_mm, normals : (N, 3) ndarray
        The surface grid [mm] and its unit normals (:func:`surface_normals`).
    tree : scipy.spatial.cKDTree, optional
        Of ``points_mm`` (built here when None).

    Returns
    -------
    (len(cavities),) ndarray [mm]
    """
    if not len(cavities):
        return np.zeros(0)
    from scipy.spatial import cKDTree
    tree = tree if tree is not None else cKDTree(points_mm)
    px = [obj[["x_px", "y_px"]].to_numpy(float)[cavities[col].to_numpy(np.int64) - 1]
          for obj, col in zip(objects, ("label1", "label2"))]
    pinhole = [replace(cam, dist=np.zeros_like(cam.dist)) for cam in cams]
    X = triangulate(px[0], px[1], *pinhole)
    _, j = tree.query(X)
    return np.einsum("ij,ij->i", X - np.asarray(points_mm)[j], np.asarray(normals)[j])


def drop_off_wall(cavities: pd.DataFrame, point_cavity, objects, *, cams, points_mm, normals,
                  tree=None, margin_mm: float | None = 0.3,
                  max_radius_mm: float = 1.5) -> tuple[pd.DataFrame, np.ndarray, int]:
    """The stage-04 post-filter of bubbles carried in the flow off the wall.

    Surface cavitation touches the foil: the stereo centroid of a wall cavity lies on the
    surface (a flat footprint) or within its radius of it (a cap: about 0.4 R, a sphere
    resting on the wall: R). A bubble travelling in the flow a few millimetres off the wall
    is seen by both cameras, stereo-matched, and its silhouettes, projected onto the foil,
    still share a few surface points: without this rule it counts as a small cavity wherever
    the flow carries it, far downstream of the collapse (condition A's twin: false detections
    at x/c 0.54, beyond the truth's extent 0.50). Rule: a single cavity (``kind == 'cavity'``)
    of equivalent radius ``R = sqrt(area / pi) <= max_radius_mm`` whose height
    (:func:`wall_heights_mm`) exceeds ``R + margin_mm`` is dropped. Larger objects and
    agglomerates are exempt (their two silhouettes' centroids need not correspond, so the
    height of their triangulated centroid is not their height).

    Parameters
    ----------
    cavities : DataFrame
        One frame's matched cavities (``cavity``, ``label1``, ``label2``, ``area_mm2``,
        ``kind``).
    point_cavity : (N,) int ndarray
        Cavity index (``cavity``) of each surface point, -1 none.
    objects, cams, points_mm, normals, tree
        See :func:`wall_heights_mm`.
    margin_mm : float or None
        ``cavities.filter.off_wall_margin_mm`` [mm]; None: nothing is dropped.
    max_radius_mm : float
        ``cavities.filter.off_wall_max_radius_mm`` [mm].

    Returns
    -------
    (cavities, point_cavity, n_dropped)
        New objects: the kept rows with their ``height_mm`` [mm], the point index without the
        dropped cavities, and how many were dropped.
    """
    cav = cavities.copy()
    kpt = np.asarray(point_cavity).copy()
    cav["height_mm"] = wall_heights_mm(cav, objects, cams=cams, points_mm=points_mm,
                                       normals=normals, tree=tree)
    if margin_mm is None or not len(cav):
        return cav, kpt, 0
    r_eq = np.sqrt(np.maximum(cav["area_mm2"].to_numpy(float), 0.0) / np.pi)
    off = ((cav["kind"] == "cavity").to_numpy() & (r_eq <= float(max_radius_mm))
           & (cav["height_mm"].to_numpy() > r_eq + float(margin_mm)))
    if off.any():
        kpt[np.isin(kpt, cav.loc[off, "cavity"].to_numpy())] = -1
        cav = cav.loc[~off].reset_index(drop=True)
    return cav, kpt, int(off.sum())


# --------------------------------------------------------------------------------------------
# the run's statistics
# --------------------------------------------------------------------------------------------

def _omit():
    return field(default=None, metadata={"omit_none": True})


@dataclass
class CavitiesSummary(Summary):
    """What ``04_summary.json`` holds (:func:`summarise`; the twin's ``twin_truth`` is set by
    the stage from :func:`cavilib.synth.score.cavity_truth_summary`)."""

    condition: str
    sigma_ratio: float
    sigma_v: float
    n_frames: int
    n_cavities: int
    kinds: dict
    statistics_population: dict
    n_surface_points: int
    chordwise: list
    extent_x_c: list | None
    ica_tca_mean: float | None
    total_cavitation_area_mm2: float
    collapse_region: list | None
    collapse_region_median_area: list | None
    occupancy_profile: dict
    resolution_mm2: float | None
    pixel_footprint_mm2: dict
    resolution_element_mm2: dict
    filter: dict
    matching: dict
    executor: str
    twin_truth: dict | None = _omit()

    def to_dict(self) -> dict:
        """The JSON's dict; on the twin also the top-level copies ``area_error``,
        ``segmentation_iou`` and ``ica_tca_truth`` of the truth's headline numbers."""
        d = super().to_dict()
        if self.twin_truth is not None:
            d["area_error"] = d["twin_truth"]["area_error"]
            d["segmentation_iou"] = d["twin_truth"]["segmentation_iou"]
            d["ica_tca_truth"] = d["twin_truth"].get("ica_tca_true")
        return d


def _chordwise_json(dist: pd.DataFrame) -> list:
    rows = []
    for r in dist.itertuples(index=False):
        rows.append({"x_c_lo": float(r.x_c_lo), "x_c_hi": float(r.x_c_hi), "n": int(r.n),
                     "median": None if not np.isfinite(r.median) else float(r.median),
                     "q25": None if not np.isfinite(r.q25) else float(r.q25),
                     "q75": None if not np.isfinite(r.q75) else float(r.q75)})
    return rows


def _safe(fn, *a, **k):
    try:
        return fn(*a, **k)
    except InputError as exc:
        log.warning("%s", exc)
        return None


def _pair(v):
    return None if v is None else [float(v[0]), float(v[1])]


def summarise(cavities: pd.DataFrame, occupancy, reports: list, *, projections, surface: dict,
              n_frames: int, bins, extent_min_fraction: float, condition, executor: str):
    """The run's statistics of stage 04.

    Parameters
    ----------
    cavities : DataFrame
        Every frame's :func:`measure_frame` table.
    occupancy : stats.Occupancy
        The streaming per-point occupancy of the run.
    reports : list of dict
        Every frame's ``report``.
    projections : (SurfaceProjection 1, SurfaceProjection 2)
    surface : dict
        ``area_mm2``, ``x_c``, ``grid_shape`` of the surface grid.
    n_frames : int
    bins : ndarray
        Chordwise bin edges [-].
    extent_min_fraction : float
        :func:`cavilib.stats.occupancy_extent` threshold [-].
    condition : params condition (``name``, ``sigma_ratio``, ``sigma_v``).
    executor : str
        The executor kind (recorded).

    Returns
    -------
    summary : CavitiesSummary
    distribution : DataFrame or None
        Chordwise distribution of the single cavities (Figs. 9-11 "without agglomerates").
    """
    cavs = cavities
    single = single_cavities(cavs)
    dist = stats.chordwise_distribution(cavs[single], bins=bins) if single.any() else None
    dist_all = stats.chordwise_distribution(cavs, bins=bins) if len(cavs) else None
    occ = occupancy
    extent = _safe(stats.occupancy_extent, occ.count, surface["x_c"], n_frames=occ.n_frames,
                   min_fraction=extent_min_fraction)
    ica = _safe(stats.ica_tca, occ) if occ.total_mm2 > 0 else None
    # collapse region from the occupancy profile: where the vapour disappears along the chord
    # (a sheet is one cavity; the per-cavity median would put it at its centroid); the paper's
    # per-cavity median-area version is kept as collapse_region_median_area
    occ_prof = stats.occupancy_profile(occ, surface["x_c"], bins=bins)
    collapse = _safe(stats.collapse_region, distribution=occ_prof, value_column="occupancy")
    collapse_med = _safe(stats.collapse_region, cavs, bins=bins, distribution=dist_all) \
        if dist_all is not None else None
    filt = {r: 0 for r in FILTER_REASONS + ("n_flagged", "n_removed")}
    for rep in reports:
        for cam in rep["filter"].values():
            for k2, v in cam.items():
                filt[k2] += v
    both = projections[0].in_image & projections[1].in_image
    area = np.asarray(surface["area_mm2"])
    pix_area = []
    for pr in projections:   # surface area per image pixel: total area / pixels hit
        n_pix = len(np.unique(pr.flat_index[both]))
        pix_area.append(float(area[both].sum() / max(n_pix, 1)))
    res_el = [resolution_element_mm2(pr.px, surface["grid_shape"], surface["area_mm2"], both)
              for pr in projections]
    kind = cavs["kind"] if len(cavs) else None
    summary = CavitiesSummary(
        condition=condition.name, sigma_ratio=condition.sigma_ratio, sigma_v=condition.sigma_v,
        n_frames=int(n_frames), n_cavities=int(len(cavs)),
        kinds={"cavity": int(single.sum()),
               "cavity_touching_border": int(((kind == "cavity") & cavs["touches_border"]).sum())
               if len(cavs) else 0,
               "agglomerate": int((kind == "agglomerate").sum()) if len(cavs) else 0,
               "agglomerate_touching_border": int(((kind == "agglomerate")
                                                   & cavs["touches_border"]).sum())
               if len(cavs) else 0},
        statistics_population={"chordwise, area error": "kind == 'cavity' and not "
                               "touches_border",
                               "occupancy, I_ca/T_ca, extent, collapse region":
                               "all (cavities + agglomerates, border-cut included)"},
        n_surface_points=int(len(surface["area_mm2"])),
        chordwise=_chordwise_json(dist) if dist is not None else [],
        extent_x_c=_pair(extent), ica_tca_mean=ica,
        total_cavitation_area_mm2=float(occ.total_mm2), collapse_region=_pair(collapse),
        collapse_region_median_area=_pair(collapse_med),
        occupancy_profile={"x_c_mid": occ_prof["x_c_mid"].round(5).tolist(),
                           "occupancy": [None if not np.isfinite(v) else round(float(v), 6)
                                         for v in occ_prof["occupancy"]]},
        resolution_mm2=float(np.min(surface["area_mm2"][both])) if both.any() else None,
        pixel_footprint_mm2={"cam1": pix_area[0], "cam2": pix_area[1]},
        # Table 3's resolution element: the foil area of one pixel (median over the surface
        # cells seen by both cameras, coarser camera), see resolution_element_mm2
        resolution_element_mm2={"cam1": res_el[0], "cam2": res_el[1]},
        filter=filt,
        matching={"removed_epipolar": int(sum(r["removed_epipolar"] for r in reports)),
                  "removed_homography": int(sum(r["removed_homography"] for r in reports)),
                  "n_pairs": int(sum(r["n_pairs"] for r in reports)),
                  "n_rescued_pairs": int(sum(r["n_rescued_pairs"] for r in reports)),
                  "n_kept_cam1": int(sum(r["n_kept"][0] for r in reports)),
                  "n_kept_cam2": int(sum(r["n_kept"][1] for r in reports))},
        executor=executor)
    return summary, dist


# --------------------------------------------------------------------------------------------
# several conditions side by side (Figs. 9-12, §4.1)
# --------------------------------------------------------------------------------------------

def global_values(summaries) -> pd.DataFrame:
    """Fig. 12 data from 04 summaries (dicts): extent, I_ca/T_ca and collapse region per
    condition, by decreasing sigma ratio (the first summary of a condition is kept)."""
    rows = []
    for s in summaries:
        ext = s.get("extent_x_c") or [np.nan, np.nan]
        col = s.get("collapse_region") or [np.nan, np.nan]
        rows.append({"condition": s["condition"], "sigma_ratio": s["sigma_ratio"],
                     "sigma_v": s["sigma_v"], "extent_start": ext[0], "extent_end": ext[1],
                     "ica_tca": s.get("ica_tca_mean"), "collapse_start": col[0],
                     "collapse_end": col[1]})
    df = pd.DataFrame(rows).drop_duplicates("condition").set_index("condition")
    return df.sort_values("sigma_ratio", ascending=False)


def condition_distributions(items, *, n_bins: int) -> tuple[dict, list]:
    """Figs. 9-11(b) of several conditions: ``items`` (condition, cavity table) pairs.

    Returns ``({name: {"single", "all", "sigma_ratio", "figure"}}, [names without single
    cavities])``, ordered by decreasing sigma ratio (A, B, C).
    """
    out, empty = {}, []
    for cond, cavs in sorted(items, key=lambda it: -it[0].sigma_ratio):
        d1, d2 = distributions(cavs, n_bins=n_bins)
        if d1 is None:
            empty.append(cond.name)
            continue
        out[cond.name] = {"single": d1, "all": d2, "sigma_ratio": cond.sigma_ratio,
                          "figure": figure_name(cond.name)}
    return out, empty


def _paper_global() -> pd.DataFrame:
    from .paper import PAPER
    rows = {}
    for c, ratio in (("A", 0.97), ("B", 0.93), ("C", 0.89)):
        rows[c] = {"sigma_ratio": ratio, "ica_tca": PAPER.loc[f"{c}.ica_tca", "value"],
                   "extent_end": PAPER.loc[f"{c}.extent_end_x_c", "value"],
                   "collapse": PAPER.loc[f"{c}.collapse_x_c", "value"]}
    df = pd.DataFrame.from_dict(rows, orient="index")
    df.index.name = "condition"
    df["sigma_v"] = df["sigma_ratio"] * 0.66
    return df


#: the paper's Fig. 12 values (§4.1.1-4.1.3, from :data:`cavilib.paper.PAPER`) at
#: sigma_v = ratio * sigma_vi (0.66)
PAPER_GLOBAL = _paper_global()

#: the paper's figure of the chordwise distribution of each condition
FIGURE_OF_CONDITION = {"A": "Fig. 9", "B": "Fig. 10", "C": "Fig. 11"}


def figure_name(condition: str) -> str:
    """"Fig. 9" / "Fig. 10" / "Fig. 11": the paper's chordwise figure of a run's condition."""
    from .paper import condition_letter
    return FIGURE_OF_CONDITION[condition_letter(condition)]


def distributions(cavities: pd.DataFrame, *, n_bins: int) -> tuple:
    """(single cavities, all cavities) chordwise distributions of a cavity table; the first is
    Figs. 9-11(b) "without agglomerates", the second includes them (None when empty)."""
    bins = np.linspace(0.0, 1.0, int(n_bins) + 1)
    single = single_cavities(cavities)
    d1 = stats.chordwise_distribution(cavities[single], bins=bins) if single.any() else None
    d2 = stats.chordwise_distribution(cavities, bins=bins) if len(cavities) else None
    return d1, d2


def paper_marks(names) -> dict:
    """The paper's maximum and collapse positions of each run's condition, for
    :func:`cavilib.plots.condition_distributions`."""
    from .paper import PAPER, condition_letter
    out = {}
    for n in names:
        c = condition_letter(n)
        m = {}
        for key, lab in ((f"{c}.max_x_c", "max"), (f"{c}.collapse_x_c", "collapse")):
            if key in PAPER.index:
                m[lab] = float(PAPER.loc[key, "value"])
        out[n] = m
    return out
