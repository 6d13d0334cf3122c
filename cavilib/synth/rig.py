"""The twin's optical rig: two stereo cameras and a fast camera behind the tunnel window.

The cameras sit close to the window, each with its sensor at 10 degrees to it (paper §2), looking
at the suction side of the foil through air, PMMA and water. Their lenses carry every OpenCV
distortion family (radial, tangential, thin prism and a small sensor tilt of a Scheimpflug
adapter), so none of the eight calibration models of Table 2 is exact, and refraction makes the
pinhole model itself an approximation, as in the paper (§3.1).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..optics import (Camera, Window, look_at, plate_deflection_amplitude_mm,
                      tunnel_pressure_pa)

__all__ = ["TwinRig", "make_rig", "window_for_condition", "P_ATM_PA"]

P_ATM_PA = 101325.0
#: aim point of the fast camera [mm]: the middle of the single bubbles' life (x/c ~ 0.27)
FAST_TARGET_MM = (55.0, 0.0, 14.0)
#: chordwise width of the fast camera's field in air at the aim point [mm]
FAST_FIELD_WIDTH_MM = 122.0


@dataclass(frozen=True)
class TwinRig:
    """True cameras and window of the twin. ``window`` is the undeflected (atmospheric) window."""

    cam1: Camera
    cam2: Camera
    fast: Camera
    window: Window | None

    def cameras(self) -> dict:
        return {"cam1": self.cam1, "cam2": self.cam2, "fast": self.fast}

    def to_dict(self) -> dict:
        return {"cam1": self.cam1.to_dict(), "cam2": self.cam2.to_dict(),
                "fast": self.fast.to_dict(),
                "window": None if self.window is None else self.window.to_dict()}


def _lens(seed_offset: int, rng: np.random.Generator) -> np.ndarray:
    """A realistic lens: barrel distortion, small decentring, thin prism and sensor tilt."""
    k1 = -0.11 + 0.02 * rng.standard_normal()
    k2 = 0.09 + 0.02 * rng.standard_normal()
    p1, p2 = 4e-4 * rng.standard_normal(2)
    k3 = -0.03 + 0.01 * rng.standard_normal()
    k4, k5, k6 = 0.0, 0.0, 0.0
    s1, s2, s3, s4 = 3e-4 * rng.standard_normal(4)
    tau_x, tau_y = np.deg2rad(0.25) * rng.standard_normal(2)
    return np.array([k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tau_x, tau_y])


def make_rig(*, image_size=(1280, 800), fast_image_size=(640, 400), refraction: bool = True,
             standoff_mm: float = 300.0, sensor_angle_deg: float = 10.0,
             target_mm=(85.0, 0.0, 5.0), field_width_mm: float = 190.0,
             fast_target_mm=FAST_TARGET_MM, fast_field_width_mm: float = FAST_FIELD_WIDTH_MM,
             window: Window | None = None, seed: int = 0) -> TwinRig:
    """Build the twin's rig.

    Parameters
    ----------
    image_size, fast_image_size : (width, height) [px]
        Stereo and fast camera sensors.
    refraction : bool
        False removes the window (cameras in water): the pinhole + distortion model is then exact,
        which the calibration tests use to check recovery of the true parameters.
    standoff_mm : float
        Height of the camera centres above the chord plane [mm] (the window's air side is at
        ``window.z_air_mm``, by default 100 mm, so the cameras are 200 mm from the window).
    sensor_angle_deg : float
        Angle between each stereo sensor and the window plane [deg] (§2: ten degrees).
    target_mm : (3,) [mm]
        The point both optical axes aim at.
    field_width_mm : float
        Chordwise width of the stereo field of view at the target [mm]; sets the focal length.
    fast_target_mm : (3,) [mm]
        The point the fast camera's optical axis aims at. The fast camera (the Phantom of §2)
        follows single bubbles over their whole life, from inception near the leading edge
        (x/c ~ 0.02-0.05) to their last collapse (x/c ~ 0.3-0.55), so its field covers
        x/c ~ 0 to ~0.55 on a spanwise strip (|y| < ~36 mm) narrower than the stereo field,
        at ~2.8 px/mm per 320 px of sensor width (default: aimed at x = 55 mm, x/c = 0.27).
    fast_field_width_mm : float
        Chordwise width of the fast field at the target in air [mm] (sets its focal length; the
        window's refraction shrinks the field seen on the foil by ~10 %).
    seed : int
        Draws the lens coefficients.
    """
    rng = np.random.default_rng(seed)
    window = Window() if window is None else window
    target = np.asarray(target_mm, float)
    h = standoff_mm - target[2]
    off = h * np.tan(np.deg2rad(sensor_angle_deg))
    w, hgt = image_size
    f = w * h / field_width_mm
    cams = []
    for name, sign in (("cam1", -1.0), ("cam2", 1.0)):
        centre = target + np.array([0.0, sign * off, h])
        R, T = look_at(centre, target, up=(0.0, 1.0, 0.0))
        K = np.array([[f * (1 + 0.002 * sign), 0, w / 2 + 6.0 * sign],
                      [0, f, hgt / 2 - 4.0 * sign], [0, 0, 1]])
        cams.append(Camera(K, _lens(0, rng), R, T, image_size, name=name))
    fw, fh = fast_image_size
    ftarget = np.asarray(fast_target_mm, float)
    fh_mm = standoff_mm - ftarget[2]
    f_fast = fw * fh_mm / float(fast_field_width_mm)
    centre = ftarget + np.array([-fh_mm * np.tan(np.deg2rad(sensor_angle_deg)), 0.0, fh_mm])
    R, T = look_at(centre, ftarget, up=(0.0, 1.0, 0.0))
    fast = Camera(np.array([[f_fast, 0, fw / 2], [0, f_fast, fh / 2], [0, 0, 1]]),
                  _lens(1, rng), R, T, fast_image_size, name="fast")
    return TwinRig(cams[0], cams[1], fast, window if refraction else None)


def window_for_condition(window: Window, *, sigma_v: float, velocity_m_s: float,
                         rho_kg_m3: float, p_vapour_pa: float, youngs_modulus_pa: float,
                         poisson: float, p_atm_pa: float = P_ATM_PA) -> Window:
    """The window under the condition's vacuum: p_inf from sigma_v (Eq. 1), clamped-plate bulge.

    The pressure difference p_atm - p_inf pushes the window into the tunnel (negative z).
    """
    p_inf = tunnel_pressure_pa(sigma_v, velocity_m_s=velocity_m_s, rho_kg_m3=rho_kg_m3,
                               p_vapour_pa=p_vapour_pa)
    w0 = plate_deflection_amplitude_mm(p_atm_pa - p_inf, panel_mm=window.panel_mm,
                                       thickness_mm=window.thickness_mm,
                                       youngs_modulus_pa=youngs_modulus_pa, poisson=poisson)
    return window.with_(bulge_mm=-w0)
