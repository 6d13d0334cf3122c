"""Tests of cavilib.aero: NACA geometry, the vortex panel method against exact potential flow."""
import numpy as np
import pandas as pd
import pytest

from cavilib import aero
from cavilib.errors import InputError


def test_naca_thickness_closed_and_open_te():
    assert aero.naca4_thickness(1.0, 0.15, closed_te=True) == pytest.approx(0.0, abs=2e-5)
    assert aero.naca4_thickness(1.0, 0.15, closed_te=False) == pytest.approx(5 * 0.15 * 0.0021, rel=1e-6)
    x = np.linspace(0, 1, 2001)
    yt = aero.naca4_thickness(x, 0.15)
    assert 2 * yt.max() == pytest.approx(0.15, rel=2e-3)
    assert x[np.argmax(yt)] == pytest.approx(0.30, abs=0.01)


def test_coordinates_ccw_closed():
    xy = aero.naca4_coordinates("0015", n_points=51, chord=0.2)
    assert xy.shape == (101, 2)
    np.testing.assert_allclose(xy[0], xy[-1], atol=1e-12)
    area2 = np.sum(xy[:-1, 0] * xy[1:, 1] - xy[1:, 0] * xy[:-1, 1])
    assert area2 > 0                                   # counter-clockwise
    assert xy[:, 0].max() == pytest.approx(0.2)


def _joukowski_exact(eps=0.1, alpha_deg=4.0, n=400):
    """Symmetric Joukowski section: exact surface speed / V at nodes and panel-mid parameters."""
    c = 1.0
    a = c + eps
    zc = -eps
    al = np.deg2rad(alpha_deg)
    th = np.linspace(0, 2 * np.pi, n + 1)          # theta = 0 is the trailing edge zeta = c
    zeta = zc + a * np.exp(1j * th)
    z = zeta + c**2 / zeta
    thm = 0.5 * (th[:-1] + th[1:])
    zm = zc + a * np.exp(1j * thm)
    gam = 4 * np.pi * a * np.sin(al)
    dw = np.exp(-1j * al) - a**2 * np.exp(1j * al) / (zm - zc) ** 2 + 1j * gam / (2 * np.pi * (zm - zc))
    q = np.abs(dw) / np.abs(1 - c**2 / zm**2)
    xy = np.column_stack([z.real, z.imag])
    chord = xy[:, 0].max() - xy[:, 0].min()
    cl_exact = 2 * gam / chord
    return xy, q, (zm + c**2 / zm).real, chord, cl_exact


def test_ellipse_surface_speed_exact():
    t = 0.15
    th = np.linspace(0, 2 * np.pi, 401)
    xy = np.column_stack([0.5 + 0.5 * np.cos(th), 0.5 * t * np.sin(th)])
    sol = aero.panel_solve(xy, 0.0)
    thm = 0.5 * (th[:-1] + th[1:])
    exact = (1 + t) * np.abs(np.sin(thm)) / np.sqrt(np.sin(thm) ** 2 + t**2 * np.cos(thm) ** 2)
    assert np.max(np.abs(np.abs(sol["vt"]) - exact)) < 0.01


def test_joukowski_with_circulation_exact():
    xy, exact, xm, chord, cl = _joukowski_exact(n=600)
    sol = aero.panel_solve(xy, 4.0)
    away = np.abs(xm - xm.max()) > 0.05 * chord       # the cusp itself is singular for panels
    err = np.abs(np.abs(sol["vt"]) - exact)[away]
    assert err.max() < 0.01
    assert sol["cl"] == pytest.approx(cl, rel=1e-3)


def test_naca0015_cpmin_and_convergence():
    vals = []
    for n in (100, 200, 400):
        cpm, x = aero.cp_min(aero.pressure_distribution("0015", 0.0, n_panels=n))
        vals.append(-cpm)
    d1, d2 = abs(vals[1] - vals[0]), abs(vals[2] - vals[1])
    assert d2 < 0.6 * d1                                # converging
    assert abs(vals[2] - vals[1]) / vals[2] < 0.01
    assert vals[2] == pytest.approx(0.52, abs=0.01)
    assert 0.10 < x < 0.16
    df = aero.pressure_distribution("0015", 0.0, n_panels=200)
    up, lo = df[df.side == "upper"], df[df.side == "lower"]
    np.testing.assert_allclose(up.cp.to_numpy(), lo.cp.to_numpy(), atol=1e-9)   # symmetric
    np.testing.assert_allclose(df.cp, 1 - df.ue_V**2)
    assert abs(df.attrs["cl"]) < 1e-9


def test_lift_slope_thick_foil():
    cl = aero.pressure_distribution("0015", 4.0, n_panels=200).attrs["cl"]
    # thin-aerofoil theory 2*pi*alpha = 0.439; thickness raises it ~ (1 + 0.77 t) -> ~0.49
    assert 0.45 < cl < 0.52


def test_cp_table_roundtrip_and_clamping(tmp_path):
    p = tmp_path / "cp.csv"
    pd.DataFrame({"x_c": [0.0, 0.5, 1.0], "cp": [1.0, -0.5, 0.1]}).to_csv(p, index=False)
    t = aero.load_cp_table(p)
    f = aero.cp_function(t)
    np.testing.assert_allclose(f(np.array([-0.1, 0.25, 0.5, 2.0])), [1.0, 0.25, -0.5, 0.1])


def test_cp_table_errors(tmp_path):
    p = tmp_path / "bad.csv"
    pd.DataFrame({"x_c": [0.0, 50.0, 100.0], "cp": [1.0, -0.5, 0.1]}).to_csv(p, index=False)
    with pytest.raises(InputError, match="bad.csv"):
        aero.load_cp_table(p)
    pd.DataFrame({"x_c": [0.0, 0.6, 0.5], "cp": [1.0, -0.5, 0.1]}).to_csv(p, index=False)
    with pytest.raises(InputError, match="increasing"):
        aero.load_cp_table(p)
    pd.DataFrame({"x_c": [0.0, 0.5, 0.6], "cp": [1.0, np.nan, 0.1]}).to_csv(p, index=False)
    with pytest.raises(InputError, match="finite"):
        aero.load_cp_table(p)
    with pytest.raises(InputError, match="not found"):
        aero.load_cp_table(tmp_path / "none.csv")
    with pytest.raises(InputError):
        aero.naca4_coordinates("00a5")


def test_leading_edge_cp_converged_at_the_default_panel_count():
    """The run's default (params aero.n_panels) within 0.005 of 4x the panels at x/c 0.005-0.025."""
    from cavilib.params import AeroParams
    n = AeroParams().n_panels
    tab = aero.cp_convergence("0015", 0.0, n_panels=(200, n), n_reference=4 * n)
    coarse, default = tab.iloc[0], tab.iloc[1]
    assert coarse["max_abs_dcp"] > 0.01                 # 200 panels were not converged
    assert default["max_abs_dcp"] < 0.005
    assert abs(default["dcp_min"]) < 0.002 and abs(default["x_cp_min"] - 0.13) < 0.01
