"""Camera model, rays, triangulation, and refraction through a flat (or bulging) window.

Conventions
-----------
* World frame [mm]: origin at the foil's leading edge, x along the chord downstream, y spanwise,
  z normal to the chord plane towards the cameras.
* A camera maps world points ``X`` to camera coordinates ``Xc = R @ X + T`` (OpenCV's convention),
  then to pixels by the pinhole model with OpenCV's 14-coefficient distortion vector
  ``(k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tau_x, tau_y)``.
* Pixels are (x, y) = (column, row), as OpenCV has them; images are arrays of shape (rows, cols).

The window model is the multimedia (air-PMMA-water) model of the tunnel: two parallel interfaces
normal to world z, both displaced by the same smooth bulge ``w(x, y)`` under vacuum (thin-plate
bending). Rays are traced exactly by the vector form of Snell's law; projecting a water-side point
into a camera solves for the ray that reaches it (Newton on the normalised image coordinates).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from .errors import InputError, PhysicsError

__all__ = [
    "Camera", "Window", "camera_center", "projection_matrix", "project_points",
    "distort_normalized", "undistort_points", "pixel_rays", "triangulate", "refract",
    "plate_deflection_amplitude_mm", "tunnel_pressure_pa", "window_bulge_mm",
    "trace_to_water", "project_through_window", "look_at", "fundamental_matrix",
    "N_DIST",
]

N_DIST = 14


def _as_dist(dist) -> np.ndarray:
    d = np.zeros(N_DIST)
    dist = np.asarray(dist, dtype=float).ravel()
    if dist.size > N_DIST:
        raise InputError(f"distortion vector has {dist.size} coefficients; OpenCV takes at most 14")
    d[: dist.size] = dist
    return d


@dataclass(frozen=True)
class Camera:
    """A calibrated (or true) pinhole camera with OpenCV distortion.

    Attributes
    ----------
    K : (3, 3) ndarray
        Camera matrix [px].
    dist : (14,) ndarray
        OpenCV distortion coefficients (zero-padded to 14).
    R : (3, 3) ndarray
        Rotation world -> camera.
    T : (3,) ndarray
        Translation world -> camera [mm].
    image_size : tuple of int
        (width, height) [px].
    name : str
        Label such as ``"cam1"``.
    """

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple
    name: str = "cam"

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, dtype=float).reshape(3, 3))
        object.__setattr__(self, "dist", _as_dist(self.dist))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(3, 3))
        object.__setattr__(self, "T", np.asarray(self.T, dtype=float).reshape(3))
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates [mm]."""
        return camera_center(self)

    @property
    def P(self) -> np.ndarray:
        """3x4 perspective projection matrix K [R | T] (the paper's PPM, Eq. 5)."""
        return projection_matrix(self)

    def with_(self, **changes) -> "Camera":
        """A copy with some fields replaced."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": self.dist.tolist(), "R": self.R.tolist(),
                "T": self.T.tolist(), "image_size": list(self.image_size), "name": self.name}

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        return cls(K=d["K"], dist=d["dist"], R=d["R"], T=d["T"], image_size=d["image_size"],
                   name=d.get("name", "cam"))


def camera_center(camera: Camera) -> np.ndarray:
    """Camera centre C = -R^T T in world coordinates [mm]."""
    return -camera.R.T @ camera.T


def projection_matrix(camera: Camera) -> np.ndarray:
    """The 3x4 matrix K [R | T] mapping homogeneous world points [mm] to pixels."""
    return camera.K @ np.hstack([camera.R, camera.T[:, None]])


def look_at(center_mm, target_mm, up=(0.0, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation of a camera at ``center_mm`` whose optical axis points at ``target_mm``.

    Returns
    -------
    R, T : world -> camera rotation and translation [mm]. ``up`` is the world direction that
    points up in the image (image rows grow along -up); image columns grow along (axis x up).
    """
    c = np.asarray(center_mm, float)
    z = np.asarray(target_mm, float) - c
    z /= np.linalg.norm(z)
    up = np.asarray(up, float)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    return R, -R @ c


def distort_normalized(xy: np.ndarray, camera: Camera) -> np.ndarray:
    """Apply the camera's distortion and K to normalised image coordinates.

    Parameters
    ----------
    xy : (N, 2) ndarray
        Ideal normalised coordinates (X/Z, Y/Z) in the camera frame [-].

    Returns
    -------
    (N, 2) ndarray of pixels (x, y) = (col, row).
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    pts = np.hstack([xy, np.ones((len(xy), 1))])
    out, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K,
                               camera.dist)
    return out.reshape(-1, 2)


def project_points(points_mm: np.ndarray, camera: Camera) -> np.ndarray:
    """Project world points [mm] into the camera by the pinhole model with distortion (Eq. 2).

    Parameters
    ----------
    points_mm : (N, 3) ndarray
        World points [mm].
    camera : Camera

    Returns
    -------
    (N, 2) ndarray of pixels (x, y) = (col, row).
    """
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    rvec, _ = cv2.Rodrigues(camera.R)
    out, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, camera.T, camera.K, camera.dist)
    return out.reshape(-1, 2)


def undistort_points(px: np.ndarray, camera: Camera, *, iterations: int = 40) -> np.ndarray:
    """Invert the distortion: pixels -> ideal normalised coordinates (X/Z, Y/Z).

    Uses OpenCV's iterative undistortion to convergence (``iterations``, 1e-12 tolerance), which
    inverts the full 14-coefficient model to sub-1e-6 px for realistic lenses.

    Parameters
    ----------
    px : (N, 2) ndarray
        Pixels (x, y) = (col, row).

    Returns
    -------
    (N, 2) ndarray of normalised coordinates [-].
    """
    px = np.asarray(px, dtype=float).reshape(-1, 2)
    if len(px) == 0:
        return np.zeros((0, 2))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iterations, 1e-12)
    out = cv2.undistortPoints(px.reshape(-1, 1, 2), camera.K, camera.dist, R=np.eye(3), P=np.eye(3),
                              criteria=crit)
    return out.reshape(-1, 2)


def pixel_rays(px: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World rays through pixels.

    Returns
    -------
    origins : (N, 3) ndarray
        The camera centre, repeated [mm].
    directions : (N, 3) ndarray
        Unit directions in the world frame [-].
    """
    xy = undistort_points(px, camera)
    d_cam = np.hstack([xy, np.ones((len(xy), 1))])
    d = d_cam @ camera.R  # R^T @ d for each row
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(camera.center, d.shape).copy(), d


def triangulate(px1: np.ndarray, px2: np.ndarray, cam1: Camera, cam2: Camera) -> np.ndarray:
    """Triangulate stereo correspondences by linear (DLT) triangulation on undistorted points.

    Parameters
    ----------
    px1, px2 : (N, 2) ndarray
        Matching pixels in camera 1 and 2, (x, y) = (col, row).

    Returns
    -------
    (N, 3) ndarray of world points [mm].
    """
    px1 = np.asarray(px1, float).reshape(-1, 2)
    px2 = np.asarray(px2, float).reshape(-1, 2)
    if px1.shape != px2.shape:
        raise InputError(f"triangulate: {len(px1)} points in camera 1 but {len(px2)} in camera 2")
    if len(px1) == 0:
        return np.zeros((0, 3))
    n1 = undistort_points(px1, cam1)
    n2 = undistort_points(px2, cam2)
    P1 = np.hstack([cam1.R, cam1.T[:, None]])
    P2 = np.hstack([cam2.R, cam2.T[:, None]])
    Xh = cv2.triangulatePoints(P1, P2, n1.T.copy(), n2.T.copy())
    return (Xh[:3] / Xh[3]).T


def fundamental_matrix(cam1: Camera, cam2: Camera) -> np.ndarray:
    """Fundamental matrix F with x2^T F x1 = 0 for undistorted pixels (pinhole part only)."""
    R = cam2.R @ cam1.R.T
    t = cam2.T - R @ cam1.T
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    F = np.linalg.inv(cam2.K).T @ E @ np.linalg.inv(cam1.K)
    return F / np.linalg.norm(F)


# --------------------------------------------------------------------------------------------
# Window: refraction and deflection
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Window:
    """A flat air-PMMA-water window normal to world z, optionally bulging under vacuum.

    Attributes
    ----------
    z_water_mm : float
        Height of the water-side surface above the chord plane [mm] (undeflected).
    thickness_mm : float
        PMMA thickness [mm].
    n_air, n_pmma, n_water : float
        Refractive indices [-].
    panel_mm : tuple of float
        Free (clamped) panel size (a along x, b along y) [mm].
    center_mm : tuple of float
        Panel centre (x, y) [mm].
    bulge_mm : float
        Central deflection [mm]; negative is towards the water (vacuum inside the tunnel).
    """

    z_water_mm: float = 60.0
    thickness_mm: float = 40.0
    n_air: float = 1.0003
    n_pmma: float = 1.491
    n_water: float = 1.333
    panel_mm: tuple = (600.0, 400.0)
    center_mm: tuple = (100.0, 0.0)
    bulge_mm: float = 0.0

    @property
    def z_air_mm(self) -> float:
        return self.z_water_mm + self.thickness_mm

    def with_(self, **changes) -> "Window":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else float(v))
                for k, v in self.__dict__.items()}


def tunnel_pressure_pa(sigma_v: float, *, velocity_m_s: float, rho_kg_m3: float,
                       p_vapour_pa: float) -> float:
    """Free-stream static pressure from the cavitation number (Eq. 1): p = pv + sigma * rho V^2 / 2 [Pa]."""
    return p_vapour_pa + sigma_v * 0.5 * rho_kg_m3 * velocity_m_s ** 2


def plate_deflection_amplitude_mm(delta_p_pa: float, *, panel_mm=(600.0, 400.0),
                                  thickness_mm: float = 40.0, youngs_modulus_pa: float = 3.2e9,
                                  poisson: float = 0.37) -> float:
    """Central deflection of a clamped rectangular plate under uniform pressure [mm].

    w0 = alpha * q * a^4 / D with D = E t^3 / (12 (1 - nu^2)), a the short side and alpha from
    Timoshenko & Woinowsky-Krieger (Table 35, clamped edges, interpolated in b/a).
    """
    if thickness_mm <= 0 or youngs_modulus_pa <= 0:
        raise PhysicsError("plate thickness and Young's modulus must be positive")
    a, b = sorted(float(v) for v in panel_mm)
    ratio = b / a
    table_r = np.array([1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 10.0])
    table_a = np.array([0.00126, 0.00150, 0.00172, 0.00191, 0.00207, 0.00220, 0.00230, 0.00238,
                        0.00245, 0.00249, 0.00254, 0.00260])
    alpha = float(np.interp(ratio, table_r, table_a))
    t = thickness_mm * 1e-3
    D = youngs_modulus_pa * t ** 3 / (12.0 * (1.0 - poisson ** 2))
    return alpha * delta_p_pa * (a * 1e-3) ** 4 / D * 1e3


def window_bulge_mm(x_mm, y_mm, window: Window):
    """Deflection w(x, y) [mm] and its gradient (dw/dx, dw/dy) [-] of the window surfaces.

    The clamped-plate first-mode shape w = w0 (1 - u^2)^2 (1 - v^2)^2, u = 2(x - xc)/a,
    v = 2(y - yc)/b, zero with zero slope on the clamped edge.
    """
    a, b = window.panel_mm
    u = np.clip(2.0 * (np.asarray(x_mm) - window.center_mm[0]) / a, -1, 1)
    v = np.clip(2.0 * (np.asarray(y_mm) - window.center_mm[1]) / b, -1, 1)
    fu, fv = (1 - u ** 2) ** 2, (1 - v ** 2) ** 2
    w = window.bulge_mm * fu * fv
    dwdx = window.bulge_mm * (-4 * u * (1 - u ** 2)) * (2.0 / a) * fv
    dwdy = window.bulge_mm * fu * (-4 * v * (1 - v ** 2)) * (2.0 / b)
    return w, dwdx, dwdy


def refract(d: np.ndarray, normal: np.ndarray, n1: float, n2: float) -> np.ndarray:
    """Refract unit directions ``d`` at an interface with unit ``normal`` (vector Snell's law).

    The normal may point either way; it is flipped to face the incoming ray. Total internal
    reflection cannot occur for the air -> PMMA -> water sequence at the angles used, and is
    reported as an error if it does.
    """
    d = np.asarray(d, float)
    n = np.asarray(normal, float)
    cos_i = -np.sum(n * d, axis=-1, keepdims=True)
    n = np.where(cos_i < 0, -n, n)
    cos_i = np.abs(cos_i)
    r = n1 / n2
    k = 1.0 - r ** 2 * (1.0 - cos_i ** 2)
    if np.any(k < 0):
        raise PhysicsError("total internal reflection at the window: a ray is too oblique")
    t = r * d + (r * cos_i - np.sqrt(k)) * n
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


def _intersect_surface(o, d, z0, window: Window, iterations: int = 4):
    """Intersect rays with the surface z = z0 + w(x, y); return points and unit normals."""
    s = (z0 - o[:, 2]) / d[:, 2]
    p = o + s[:, None] * d
    if window.bulge_mm != 0.0:
        for _ in range(iterations):  # fixed point: w is sub-millimetre with slopes ~1e-3
            w, _, _ = window_bulge_mm(p[:, 0], p[:, 1], window)
            s = (z0 + w - o[:, 2]) / d[:, 2]
            p = o + s[:, None] * d
        _, gx, gy = window_bulge_mm(p[:, 0], p[:, 1], window)
        nrm = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    else:
        nrm = np.broadcast_to(np.array([0.0, 0.0, 1.0]), p.shape)
    return p, nrm


def trace_to_water(origins: np.ndarray, directions: np.ndarray, window: Window | None):
    """Trace rays from the cameras (in air) through the window into the water.

    Parameters
    ----------
    origins, directions : (N, 3) ndarray
        Ray origins [mm] (above the window) and unit directions.
    window : Window or None
        None means no window (a camera in water, or refraction switched off).

    Returns
    -------
    points, directions : (N, 3) ndarrays
        A point on each water-side ray [mm] and its unit direction.
    """
    o = np.asarray(origins, float).reshape(-1, 3)
    d = np.asarray(directions, float).reshape(-1, 3)
    if window is None:
        return o, d
    p1, n1 = _intersect_surface(o, d, window.z_air_mm, window)
    d1 = refract(d, n1, window.n_air, window.n_pmma)
    p2, n2 = _intersect_surface(p1, d1, window.z_water_mm, window)
    d2 = refract(d1, n2, window.n_pmma, window.n_water)
    return p2, d2


def _water_hit_on_plane(xy_norm, camera: Camera, window: Window | None, z_target):
    """Where the water-side ray of normalised coordinates crosses the plane z = z_target [mm]."""
    d_cam = np.hstack([xy_norm, np.ones((len(xy_norm), 1))])
    d = d_cam @ camera.R
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(camera.center, d.shape)
    p, dw = trace_to_water(o, d, window)
    s = (z_target - p[:, 2]) / dw[:, 2]
    return (p + s[:, None] * dw)[:, :2]


def project_through_window(points_mm: np.ndarray, camera: Camera, window: Window | None, *,
                           tol_mm: float = 1e-9, max_iter: int = 30) -> np.ndarray:
    """Project water-side world points into a camera through the window, exactly.

    For each point, Newton's method finds the ideal normalised image coordinates whose ray,
    refracted at both window surfaces, passes through the point; the lens distortion is then
    applied. Vectorised over points; converges in 3-6 iterations to ``tol_mm``.

    Parameters
    ----------
    points_mm : (N, 3) ndarray
        World points below the window [mm].
    camera : Camera
        The true (physical) camera, in air.
    window : Window or None
        None gives the plain pinhole projection.

    Returns
    -------
    (N, 2) ndarray of pixels (x, y) = (col, row).
    """
    pts = np.asarray(points_mm, float).reshape(-1, 3)
    if window is None or len(pts) == 0:
        return project_points(pts, camera)
    if np.any(pts[:, 2] >= window.z_water_mm - 1e-6):
        raise InputError("project_through_window: points must lie below the window's water side")
    xc = pts @ camera.R.T + camera.T
    xy = xc[:, :2] / xc[:, 2:3]  # pinhole start, refraction shifts it by a few percent
    z = pts[:, 2]
    h = 1e-7
    active = np.ones(len(pts), bool)
    for _ in range(max_iter):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        q = xy[idx]
        f0 = _water_hit_on_plane(q, camera, window, z[idx]) - pts[idx, :2]
        fx = (_water_hit_on_plane(q + [h, 0], camera, window, z[idx]) - pts[idx, :2] - f0) / h
        fy = (_water_hit_on_plane(q + [0, h], camera, window, z[idx]) - pts[idx, :2] - f0) / h
        J = np.stack([fx, fy], axis=2)  # (n, 2, 2): columns are d f / d x, d f / d y
        step = np.linalg.solve(J, f0[..., None])[..., 0]
        xy[idx] = q - step
        done = np.linalg.norm(f0, axis=1) < tol_mm
        active[idx[done]] = False
    return distort_normalized(xy, camera)
