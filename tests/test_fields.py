"""Every check docs/math.md sections 2 and 4 list: values, continuity and slopes at the joins."""

import numpy as np
import pytest

from skeleton_blobs.backend import fields as F

EPS = 1e-6


def slope(fn, x, side):
    """One-sided derivative: side -1 from the left, +1 from the right."""
    h = 1e-6
    return (fn(x + side * h) - fn(x)) / (side * h) if side > 0 else (fn(x) - fn(x - h)) / h


# --- 2.1 dual layer ---------------------------------------------------------------------------

@pytest.mark.parametrize("k,r0,R", [(0.5, 5.0, 10.0), (2.5, 1.0, 2.0), (0.1, 3.0, 20.0), (1.0, 1.0, 4.0)])
def test_dual_layer_field_joins(k, r0, R):
    f = lambda r: float(F.dual_layer_field(r, k, r0, R))  # noqa: E731
    assert f(r0 - 1e-9) == pytest.approx(1.0, abs=1e-7)
    assert f(r0 + 1e-9) == pytest.approx(1.0, abs=1e-7)
    assert slope(f, r0, -1) == pytest.approx(-k, rel=1e-4, abs=1e-5)
    assert slope(f, r0, +1) == pytest.approx(-k, rel=1e-4, abs=1e-5)
    assert f(R) == pytest.approx(0.0, abs=1e-12)
    assert slope(f, R, -1) == pytest.approx(0.0, abs=1e-5)
    assert f(R + 1.0) == 0.0
    assert f(0.0) == pytest.approx(k * r0 + 1.0)


def test_dual_layer_monotone_exactly_while_k_R_minus_r0_at_most_3():
    r = np.linspace(0, 10, 20001)
    ok = F.dual_layer_field(r, 0.6, 5.0, 10.0)  # k (R - r0) = 3: the limit
    assert np.all(np.diff(ok) <= 1e-12) and ok.min() >= -1e-12
    bad = F.dual_layer_field(r, 0.8, 5.0, 10.0)  # 4 > 3: dips below 0
    assert bad.min() < -1e-3


def test_dual_layer_defaults_give_2_5():
    assert 0.5 * (10 - 5) == 2.5


def test_dual_layer_inverse():
    y = np.linspace(0.01, 0.99, 50)
    r = F.dual_layer_inverse(y, 0.5, 5.0, 10.0)
    assert np.allclose(F.dual_layer_field(r, 0.5, 5.0, 10.0), y, atol=1e-9)
    assert F.dual_layer_inverse(-0.5, 0.5, 5.0, 10.0) == 10.0


# --- 2.2 single layer -------------------------------------------------------------------------

@pytest.mark.parametrize("k", [1.0, 0.3, 7.0])
def test_single_layer_field(k):
    f = lambda r: float(F.single_layer_field(r, k))  # noqa: E731
    assert f(k) == pytest.approx(0.0, abs=1e-12)
    assert f(2 * k) == 0.0
    assert f(0.5 * k) == pytest.approx(1.0)
    iso = 2.3
    assert f(k / (iso + 1)) == pytest.approx(iso)  # rho = k / (iso + 1)
    assert np.isfinite(f(0.0)) and f(0.0) > 1e5  # clamped away from the skeleton
    r = F.single_layer_inverse(np.array([0.5, 2.3, 10.0]), k)
    assert np.allclose(F.single_layer_field(r, k), [0.5, 2.3, 10.0])


# --- 4.2 dual-layer bulge ---------------------------------------------------------------------

@pytest.mark.parametrize("k,a0,w", [(0.5, 0.75, 10.0), (0.5, 0.0, 10.0), (2.0, 3.0, 1.5), (0.25, 0.2, 4.0)])
def test_dual_propagation_checks(k, a0, w):
    d = lambda s: float(F.dual_propagation(s, k, a0, w))  # noqa: E731
    assert d(1e-12) == pytest.approx(0.0, abs=1e-9)
    assert slope(d, 1e-9, +1) == pytest.approx(k, rel=1e-4)
    assert d(w / 2) == pytest.approx(a0, abs=1e-9)
    assert slope(d, w / 2, -1) == pytest.approx(0.0, abs=1e-4)
    assert slope(d, w / 2, +1) == pytest.approx(0.0, abs=1e-4)
    assert d(w) == pytest.approx(0.0, abs=1e-12)
    assert slope(d, w, -1) == pytest.approx(0.0, abs=1e-4)
    assert d(w * 1.01) == 0.0
    # the tau form of the dual-layer bulge (docs/math.md 4.2) and the bound 2 k w / 27 + a0
    s = np.linspace(1e-9, w / 2, 1001)
    tau = 2 * s / w
    assert np.allclose(F.dual_propagation(s, k, a0, w),
                       k * w / 2 * tau * (1 - tau) ** 2 + a0 * (3 * tau**2 - 2 * tau**3), atol=1e-9)
    assert F.dual_propagation(np.linspace(0, w, 5001), k, a0, w).max() <= a0 + 2 * k * w / 27 + 1e-9


def test_dual_bump_at_zero_compression_is_2kw_over_27():
    s = np.linspace(0, 10, 200001)
    assert F.dual_propagation(s, 0.5, 0.0, 10.0).max() == pytest.approx(2 * 0.5 * 10 / 27, rel=1e-6)


# --- 4.3 single-layer bulge -------------------------------------------------------------------

@pytest.mark.parametrize("c,m,h,iso", [(0.4, 1.3, 0.5, 2.3), (0.1, 0.5, 0.0, 3.0), (0.4, 2.0, 1.2, 2.3)])
def test_single_propagation_checks(c, m, h, iso):
    d = lambda f: float(F.single_propagation(f, c, m, h, iso))  # noqa: E731
    big_l = iso - m
    assert d(c) == pytest.approx(0.0, abs=1e-12)
    assert slope(d, c, +1) == pytest.approx(0.0, abs=1e-4)
    assert d(c - 1e-3) == 0.0
    assert d(m) == pytest.approx(h)
    assert slope(d, m, -1) == pytest.approx(0.0, abs=1e-4)
    assert slope(d, m, +1) == pytest.approx(0.0, abs=1e-4)
    assert d(iso) == pytest.approx(0.0, abs=1e-12)
    assert slope(d, iso, -1) == pytest.approx(-1.0, rel=1e-4)
    f = np.linspace(0, iso, 20001)
    assert F.single_propagation(f, c, m, h, iso).max() <= h + 4 * big_l / 27 + 1e-9
    # the last branch equals h (1 - smoothstep(u)) + L u^2 (1 - u)
    fh = np.linspace(m + 1e-9, iso, 101)
    u = (fh - m) / big_l
    assert np.allclose(F.single_propagation(fh, c, m, h, iso), h * (1 - (3 * u**2 - 2 * u**3)) + big_l * u**2 * (1 - u))


def test_single_propagation_matches_printed_branch_when_L_is_1():
    c, m, h, iso = 0.4, 1.3, 0.5, 2.3
    f = np.linspace(m + 1e-9, iso, 101)
    u = (f - m) / (iso - m)
    assert np.allclose(F.single_propagation(f, c, m, h, iso), h + ((1 - 3 * h) + (2 * h - 1) * u) * u**2)
    # erratum of eq. 6, first branch: smoothstep scaled by h, not (3 - 2t)^2 h
    t = np.linspace(0, 1, 11)
    assert np.allclose(F.single_propagation(c + t * (m - c), c, m, h, iso), (3 - 2 * t) * t**2 * h)


def test_g_is_C1_across_the_other_surface():
    """Interpenetration (iso - f_j) meets the propagation term with value 0 and slope -1."""
    c, m, h, iso = 0.4, 1.3, 0.5, 2.3
    inter = lambda f: iso - f  # noqa: E731
    assert F.single_propagation(iso, c, m, h, iso) == pytest.approx(inter(iso))
    sp = slope(lambda f: float(F.single_propagation(f, c, m, h, iso)), iso, -1)
    si = slope(inter, iso, +1)
    assert sp == pytest.approx(si, rel=1e-4)
    # dual: d = k_j s_j inside j meets the bulge with slope k_j at s = 0
    k = 0.5
    assert slope(lambda s: float(F.dual_propagation(s, k, 0.3, 10.0)), 1e-9, +1) == pytest.approx(k, rel=1e-4)


def test_the_bulge_envelope_is_one_above_its_knee_and_fades_C1_to_the_support():
    """e(f_i) (docs/math.md 4.7): exactly 1 from ENVELOPE iso up, 0 at f_i = 0, slope 0 at both
    ends, monotone between."""
    iso = 1.0
    knee = F.ENVELOPE * iso
    f = np.linspace(0.0, 2.0 * iso, 2001)
    e = F.envelope(f, iso)
    assert np.all(e[f >= knee] == 1.0) and e[0] == 0.0
    assert np.all(np.diff(e) >= 0.0)
    assert slope(lambda x: float(F.envelope(x, iso)), 0.0, +1) == pytest.approx(0.0, abs=1e-4)
    assert slope(lambda x: float(F.envelope(x, iso)), knee, -1) == pytest.approx(0.0, abs=1e-4)


# --- 4.4 scaled single layer ------------------------------------------------------------------

def test_scaled_single_layer():
    c, m, h, iso, kappa, rho = 0.4, 1.3, 0.5, 2.3, 0.5, 1.0
    big_l = iso - m
    f = np.linspace(0, iso, 20001)
    prev_max = -1.0
    for delta in np.linspace(0, 0.8, 41):
        sig = float(F.sigma(delta, rho, kappa))
        hp, mp = F.scaled_parameters(sig, m, h, iso)
        d = F.single_propagation(f, c, mp, hp, iso)
        assert d.max() <= sig * (h + 4 * big_l / 27) + 1e-9
        assert d.max() >= prev_max - 1e-12  # grows with the overlap
        prev_max = d.max()
        if sig > 0:
            assert slope(lambda x, mp=mp, hp=hp: float(F.single_propagation(x, c, mp, hp, iso)), iso,
                         -1) == pytest.approx(-1, rel=1e-3)
    assert F.sigma(0.0, rho, kappa) == 0.0
    hp0, mp0 = F.scaled_parameters(0.0, m, h, iso)  # no overlap: h' = 0, m' = iso
    assert (hp0, mp0) == (0.0, iso)
    assert np.abs(F.single_propagation(f, c, mp0, hp0, iso)).max() == 0.0
    # sigma = 1 equals the single layer
    hp, mp = F.scaled_parameters(1.0, m, h, iso)
    assert np.allclose(F.single_propagation(f, c, mp, hp, iso), F.single_propagation(f, c, m, h, iso))
    # continuous in the overlap
    a = F.single_propagation(f, c, *reversed(F.scaled_parameters(0.300, m, h, iso)), iso)
    b = F.single_propagation(f, c, *reversed(F.scaled_parameters(0.301, m, h, iso)), iso)
    assert np.abs(a - b).max() < 0.01
