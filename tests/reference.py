"""An independent reference integration of uniform GSH, written apart from `models/`.

NumPy/SciPy only: closed-form stresses of w1 for C = 1 (DESIGN.md section 1, [derived]),
the stationary T_g of n9, a = 0, no viscous stress in the control. Stress derivatives by
complex step (exact to round-off); the drained condition d(sigma_r)/dt = 0 is solved for
v_r with brentq; SciPy's Radau integrates at tight tolerance. It shares no code with the
package (parameters come in as a plain dict).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq


def pi_closed(u_r, u_a, rho, P):
    """Principal elastic stresses (pi_r, pi_a) of w1 with C = 1, closed form."""
    rho_star = (20 * P["rho_lp"] - 11 * P["rho_cp"]) / 9
    B = P["B0"] * ((rho - rho_star) / (P["rho_cp"] - rho)) ** P["n_B"]
    Delta = -(2 * u_r + u_a)
    d = u_r - u_a
    us2 = 2.0 / 3.0 * d * d
    sq = np.sqrt(Delta)
    Pd = B * sq * (Delta + us2 / (2 * P["xi"] * Delta))
    g = 2 * B * sq / P["xi"]
    return Pd - g * d / 3.0, Pd + g * 2.0 * d / 3.0


def Tg_stat(v_r, v_a, P):
    v_ll = 2 * v_r + v_a
    v_s2 = 2.0 / 3.0 * (v_r - v_a) ** 2
    S = P["eta1"] * v_s2 + P["zeta1"] * v_ll**2
    g0, g1 = P["gamma0"], P["gamma1"]
    if g1 == 0:
        return S / g0
    return (-g0 + np.sqrt(g0 * g0 + 4 * g1 * S)) / (2 * g1)


def state_rate(x, v_r, v_a, P):
    u_r, u_a, rho = x[0], x[1], x[2]
    T = Tg_stat(v_r, v_a, P)
    d = u_r - u_a
    u_ll = 2 * u_r + u_a
    one = 1 - P["alpha"]
    du_r = one * v_r - P["lambda"] * T * (d / 3.0) - P["lambda1"] * T * u_ll
    du_a = one * v_a - P["lambda"] * T * (-2.0 * d / 3.0) - P["lambda1"] * T * u_ll
    drho = -rho * (2 * v_r + v_a)
    return np.array([du_r, du_a, drho, v_r, v_a])


def grad_pi_r(x, P, h=1e-30):
    """d pi_r / d(u_r, u_a, rho) by complex step."""
    out = np.empty(3)
    for i in range(3):
        xc = np.array(x[:3], dtype=complex)
        xc[i] += 1j * h * (abs(x[i]) if x[i] != 0 else 1.0)
        out[i] = pi_closed(xc[0], xc[1], xc[2], P)[0].imag / (h * (abs(x[i]) or 1.0))
    return out


def run(P, kind, p0, e0, rho_s, rate, eps_max, n, rtol=1e-12):
    """(eps_a, eps_v, q [Pa]) at n points evenly spaced in time, compression positive."""
    rho0 = rho_s / (1 + e0)
    rho_star = (20 * P["rho_lp"] - 11 * P["rho_cp"]) / 9
    B = P["B0"] * ((rho0 - rho_star) / (P["rho_cp"] - rho0)) ** P["n_B"]
    D0 = (p0 / ((1 - P["alpha"]) * B)) ** (2.0 / 3.0)
    v_a = -rate

    def v_radial(x):
        if kind == "undrained_triaxial":
            return -v_a / 2
        g = grad_pi_r(x, P)

        def cond(v_r):
            return g @ state_rate(x, v_r, v_a, P)[:3]

        return brentq(cond, -20 * rate, 20 * rate, xtol=1e-20, rtol=1e-15, maxiter=200)

    def rhs(t, x):
        return state_rate(x, v_radial(x), v_a, P)

    t_end = eps_max / rate
    ts = np.linspace(0, t_end, n)
    x0 = np.array([-D0 / 3, -D0 / 3, rho0, 0.0, 0.0])
    atol = np.array([1e-12 * D0, 1e-12 * D0, 1e-12 * rho0, 1e-14, 1e-14])
    sol = solve_ivp(rhs, (0, t_end), x0, method="Radau", t_eval=ts, rtol=rtol, atol=atol)
    assert sol.success, sol.message
    X = sol.y
    pr, pa = pi_closed(X[0], X[1], X[2], P)
    q = (1 - P["alpha"]) * (pa - pr)
    return -X[4], np.log(X[2] / rho0), q
