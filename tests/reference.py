"""An independent reference integration of uniform GSH, written apart from `models/`.

NumPy/SciPy only: closed-form stresses of w1 for C = 1 (DESIGN.md section 1, [derived]),
the stationary T_g of n9, a = 0, no viscous stress in the control. The GSH variants
(`models/variants/`) are written out again here from their docstrings' formulas:
`variant_coefficients` gives `alpha1`, `1/tau`, `1/tau1` per unit `T_g` for a state.
Stress derivatives by complex step (exact to round-off); the drained condition
d(sigma_r)/dt = 0 is solved for v_r with brentq; SciPy's Radau integrates at tight
tolerance. It shares no code with the package (parameters come in as a plain dict).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

DELTA_R = 2.0e-3  # the reference compression of the exponent n_D


def energy_scale(rho, P):
    """`A` of `w1 = A (Delta^(2+c)/(2+c) + Delta^c u_s^2/xi)`, `c = n_D`: `B0 B1(rho)
    Delta_r^(1/2-c)` (for `c = 1/2` the seed's `B sqrt(Delta)(2 Delta^2/5 + u_s^2/xi)`)."""
    rho_star = (20 * P["rho_lp"] - 11 * P["rho_cp"]) / 9
    B = P["B0"] * ((rho - rho_star) / (P["rho_cp"] - rho)) ** P["n_B"]
    return B * DELTA_R ** (0.5 - P.get("n_D", 0.5))


def pi_closed(u_r, u_a, rho, P):
    """Principal elastic stresses (pi_r, pi_a) of w1 with C = 1, closed form:
    `pi = dw/dDelta 1 - 2 (dw/du_s^2) u*` with `dw/dDelta = A (Delta^(1+c) + c
    Delta^(c-1) u_s^2/xi)` and `dw/du_s^2 = A Delta^c/xi`."""
    c = P.get("n_D", 0.5)
    A = energy_scale(rho, P)
    Delta = -(2 * u_r + u_a)
    d = u_r - u_a
    us2 = 2.0 / 3.0 * d * d
    Pd = A * (Delta ** (1 + c) + c * Delta ** (c - 1) * us2 / P["xi"])
    g = 2 * A * Delta**c / P["xi"]
    return Pd - g * d / 3.0, Pd + g * 2.0 * d / 3.0


def Tg_stat(v_r, v_a, P):
    v_ll = 2 * v_r + v_a
    v_s2 = 2.0 / 3.0 * (v_r - v_a) ** 2
    S = P["eta1"] * v_s2 + P["zeta1"] * v_ll**2
    g0, g1 = P["gamma0"], P["gamma1"]
    if g1 == 0:
        return S / g0
    return (-g0 + np.sqrt(g0 * g0 + 4 * g1 * S)) / (2 * g1)


def variant_coefficients(u_r, u_a, rho, P, variant):
    """`(alpha1, lambda, lambda1)` of `variant` at the state (the seed's: constants)."""
    if variant == "seed":
        return 0.0, P["lambda"], P["lambda1"]
    if variant == "alpha1":
        return P["alpha1"], P["lambda"], P["lambda1"]
    Delta = -(2 * u_r + u_a)
    c = 2.0e-3 / Delta  # Delta_r/Delta
    a1, lam, lam1 = P["alpha1"] * c, P["lambda"] * c, P["lambda1"] * c
    if variant == "friction":
        return a1, lam, lam1
    p_mean = (1 - P["alpha"]) * energy_scale(rho, P) * Delta ** (1 + P.get("n_D", 0.5))
    span = P["rho_cp"] - P["rho_lp"]
    rho_c = P["rho_lp"] + span * (1 - np.exp(-((3 * p_mean / P["h_c"]) ** P["n_c"])))
    psi = (rho_c - rho) / span
    if variant.startswith("lode_saturation"):  # tanh as exponentials, to share nothing
        x = np.exp(2 * psi / P["psi_s"])
        a1 = a1 * (1 - P["k_c"] * P["psi_s"] * (x - 1) / (x + 1))
    else:
        a1 = a1 * (1 - P["k_c"] * psi)
    if variant == "critical":
        return a1, lam, lam1
    d = u_r - u_a  # u* = (d/3, d/3, -2d/3): det = -2 d^3/27, u_s^2 = 2 d^2/3
    us2 = 2 * d * d / 3 + (1e-4 * Delta) ** 2
    s = 3 * np.sqrt(6) * (-2 * d**3 / 27) / us2**1.5
    g = 1 + P["kappa"] * s if variant.startswith("lode") else 1.0
    if variant == "lode":
        return a1, lam * g, lam1
    assert variant in ("hardening", "hardening_nD", "hardening_nD_stable") \
        or variant.startswith("lode_"), variant
    if variant == "lode_volume":  # the Lode factor divides 1/tau1
        lam1 = lam1 / g
    if variant == "lode_dilatancy":  # the Lode factor on the dilatancy too
        a1 = a1 * g
    # u_s over friction's steady u_c, f = sqrt(eta1/gamma1), times the Lode factor g
    u_c = (1 - P["alpha"]) / (lam * np.sqrt(P["eta1"] / P["gamma1"]))
    x = g * np.sqrt(2 * d * d / 3) / u_c
    return a1, lam * g * (1 + P["c_h"]) / (1 + P["c_h"] * x), lam1


def sigma_closed(u_r, u_a, rho, P, variant="seed"):
    """Rate-free stresses (sigma_r, sigma_a): `(1-alpha) pi - alpha1 P_Delta u*`."""
    pr, pa = pi_closed(u_r, u_a, rho, P)
    a1 = variant_coefficients(u_r, u_a, rho, P, variant)[0]
    d = u_r - u_a
    PD = (2 * pr + pa) / 3
    one = 1 - P["alpha"]
    return one * pr - a1 * PD * d / 3, one * pa + a1 * PD * 2 * d / 3


def state_rate(x, v_r, v_a, P, variant="seed"):
    u_r, u_a, rho = x[0], x[1], x[2]
    T = Tg_stat(v_r, v_a, P)
    a1, lam, lam1 = variant_coefficients(u_r, u_a, rho, P, variant)
    d = u_r - u_a
    u_ll = 2 * u_r + u_a
    one = 1 - P["alpha"]
    dil = -(a1 / 3) * (2.0 / 3.0) * d * (v_r - v_a)  # -(alpha1/3) u*:v*
    du_r = one * v_r - lam * T * (d / 3.0) - lam1 * T * u_ll + dil
    du_a = one * v_a - lam * T * (-2.0 * d / 3.0) - lam1 * T * u_ll + dil
    drho = -rho * (2 * v_r + v_a)
    return np.array([du_r, du_a, drho, v_r, v_a])


def grad_sigma_r(x, P, variant="seed", h=1e-30):
    """d sigma_r / d(u_r, u_a, rho) by complex step."""
    out = np.empty(3)
    for i in range(3):
        xc = np.array(x[:3], dtype=complex)
        xc[i] += 1j * h * (abs(x[i]) if x[i] != 0 else 1.0)
        s = sigma_closed(xc[0], xc[1], xc[2], P, variant)[0]
        out[i] = s.imag / (h * (abs(x[i]) or 1.0))
    return out


def run(P, kind, p0, e0, rho_s, rate, eps_max, n, rtol=1e-12, variant="seed",
        direction="compression"):
    """(eps_a, eps_v, q [Pa]) at n points evenly spaced in time, compression positive."""
    rho0 = rho_s / (1 + e0)
    D0 = (p0 / ((1 - P["alpha"]) * energy_scale(rho0, P))) ** (1 / (1 + P.get("n_D", 0.5)))
    v_a = -rate if direction == "compression" else rate

    def v_radial(x):
        if kind == "undrained_triaxial":
            return -v_a / 2
        g = grad_sigma_r(x, P, variant)

        def cond(v_r):
            return g @ state_rate(x, v_r, v_a, P, variant)[:3]

        return brentq(cond, -20 * rate, 20 * rate, xtol=1e-20, rtol=1e-15, maxiter=200)

    def rhs(t, x):
        return state_rate(x, v_radial(x), v_a, P, variant)

    t_end = eps_max / rate
    ts = np.linspace(0, t_end, n)
    x0 = np.array([-D0 / 3, -D0 / 3, rho0, 0.0, 0.0])
    atol = np.array([1e-12 * D0, 1e-12 * D0, 1e-12 * rho0, 1e-14, 1e-14])
    sol = solve_ivp(rhs, (0, t_end), x0, method="Radau", t_eval=ts, rtol=rtol, atol=atol)
    assert sol.success, sol.message
    X = sol.y
    sr, sa = sigma_closed(X[0], X[1], X[2], P, variant)
    return -X[4], np.log(X[2] / rho0), sa - sr
