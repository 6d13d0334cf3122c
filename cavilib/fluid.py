"""Water properties and the cavitation number: the one place the model and the twin share.

:mod:`cavilib.rp` (the Rayleigh–Plesset model that notebook 06 fits) and :mod:`cavilib.synth`
(the digital twin that makes the data it is fitted to) both import :class:`Fluid` and
:func:`effective_sigma` from here, so that the twin never has to import the model under test
(``cavilib.synth`` does not import ``cavilib.rp``; tests/test_bubble_physics.py checks the import
graph).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError, PhysicsError

__all__ = ["Fluid", "effective_sigma", "fluid_from_params"]


@dataclass(frozen=True)
class Fluid:
    """Liquid properties (SI). Defaults: water at 20 degC.

    Attributes
    ----------
    rho : float
        Density [kg/m3].
    p_vapour : float
        Vapour pressure [Pa].
    surface_tension : float
        Surface tension S [N/m].
    nu : float
        Kinematic viscosity [m2/s].
    sound_speed : float
        Speed of sound in the liquid [m/s] (Keller–Miksis compressibility of the twin; the
        Rayleigh–Plesset model ignores it).
    """

    rho: float = 998.2
    p_vapour: float = 2339.0
    surface_tension: float = 0.0728
    nu: float = 1.0e-6
    sound_speed: float = 1482.0

    def __post_init__(self):
        for name in ("rho", "p_vapour", "surface_tension", "nu", "sound_speed"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
                raise PhysicsError(f"Fluid.{name}={v!r} must be a finite number")
        if self.rho <= 0:
            raise PhysicsError(f"Fluid.rho={self.rho!r} [kg/m3] must be > 0 (water: 998.2)")
        if self.sound_speed <= 0:
            raise PhysicsError(f"Fluid.sound_speed={self.sound_speed!r} [m/s] must be > 0 "
                               "(water: 1482)")
        for name in ("p_vapour", "surface_tension", "nu"):
            if getattr(self, name) < 0:
                raise PhysicsError(f"Fluid.{name}={getattr(self, name)!r} must be >= 0")


def fluid_from_params(params) -> Fluid:
    """The :class:`Fluid` of a run's ``fluid`` section (params keys ``fluid.*``)."""
    f = params.fluid
    return Fluid(rho=f.rho_kg_m3, p_vapour=f.p_vapour_pa, surface_tension=f.surface_tension_n_m,
                 nu=f.nu_m2_s)


def effective_sigma(sigma_ratio, sigma_vi, cp_min, *, mode="inception_scaled"):
    """Cavitation number that drives the model bubble.

    The paper's conditions are given as sigma_v / sigma_vi with the measured inception index
    sigma_vi = 0.66. The inviscid -Cp,min of NACA 0015 at alpha = 0 is only about 0.52, so with
    the nominal sigma_v = ratio * 0.66 (about 0.64 for condition A) the pressure on the foil
    never falls below the vapour pressure and the model bubble never grows explosively (only
    its gas expands, about 2x in radius for R0 = 0.3 mm at condition A; the paper notes the
    same discrepancy with Abbott's data, attributing it to nuclei / water quality). The
    ``inception_scaled`` choice keeps the distance from inception instead:
    ``sigma_eff = (sigma_v / sigma_vi) * (-Cp,min)``, i.e. the model incepts at ratio 1 exactly
    as the experiment did.

    Parameters
    ----------
    sigma_ratio : float
        sigma_v / sigma_vi [-] (0.97, 0.93, 0.89 for conditions A, B, C).
    sigma_vi : float
        Measured inception cavitation number [-] (0.66).
    cp_min : float
        Minimum pressure coefficient of the foil [-] (negative, about -0.52).
    mode : {'inception_scaled', 'nominal'}, optional
        ``nominal`` returns sigma_v = sigma_ratio * sigma_vi.

    Returns
    -------
    float
        The cavitation number sigma = (p_inf - pv) / (0.5 rho V**2) to use [-].
    """
    if not (sigma_ratio > 0 and sigma_vi > 0):
        raise PhysicsError("effective_sigma: sigma_ratio and sigma_vi must be > 0")
    if mode == "inception_scaled":
        if not cp_min < 0:
            raise PhysicsError(f"effective_sigma: cp_min={cp_min!r} must be negative")
        return float(sigma_ratio * (-cp_min))
    if mode == "nominal":
        return float(sigma_ratio * sigma_vi)
    raise InputError(f"effective_sigma: mode={mode!r}; use 'inception_scaled' or 'nominal'")
