"""An independent reference integration of von Wolffersdorff's hypoplasticity.

Written apart from `models/` from the 1996 paper's tensor form: full 3x3 tensors, mechanics
signs (tension positive), NumPy only; the drained condition `d sigma_r/dt = 0` is solved
for the radial stretching with brentq, SciPy's Radau integrates at tight tolerance.
Parameters come in as a plain dict.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq


def objective_rate(T, e, D, P):
    """Jaumann stress rate of the model (no spin in an element test)."""
    I = np.eye(3)
    trT = np.trace(T)
    Th = T / trT
    Ts = Th - I / 3.0
    ps = -trT / 3.0
    sphi = np.sin(np.radians(P["phi_c"]))
    a = np.sqrt(3.0) * (3.0 - sphi) / (2.0 * np.sqrt(2.0) * sphi)
    tpsi = np.sqrt(3.0) * np.linalg.norm(Ts)
    j2 = np.trace(Ts @ Ts)
    c3t = 0.0 if j2 < 1e-30 else -np.sqrt(6.0) * np.trace(Ts @ Ts @ Ts) / j2**1.5
    F = np.sqrt(tpsi**2 / 8 + (2 - tpsi**2) / (2 + np.sqrt(2) * tpsi * c3t)) \
        - tpsi / (2 * np.sqrt(2))
    bauer = np.exp(-(3 * ps / P["h_s"]) ** P["n"])
    ei, ec, ed = P["e_i0"] * bauer, P["e_c0"] * bauer, P["e_d0"] * bauer
    fd = ((e - ed) / (ec - ed)) ** P["alpha"]
    fe = (ec / e) ** P["beta"]
    fb = (P["h_s"] / P["n"] * (P["e_i0"] / P["e_c0"]) ** P["beta"] * (1 + ei) / ei
          * (3 * ps / P["h_s"]) ** (1 - P["n"])
          / (3 + a * a - a * np.sqrt(3) * ((P["e_i0"] - P["e_d0"])
                                          / (P["e_c0"] - P["e_d0"])) ** P["alpha"]))
    L = F * F * D + a * a * Th * np.tensordot(Th, D)
    N = fd * a * F * (Th + Ts) * np.linalg.norm(D)
    return fb * fe / np.trace(Th @ Th) * (L + N)


def run(P, kind, p0, e0, rate, eps_max, n, rtol=1e-11):
    """(eps_a, eps_v, q [Pa], p [Pa]) at n points evenly spaced in time, compression
    positive; `kind` drained_triaxial or undrained_triaxial (compression)."""
    d_a = -rate

    def stretching(x):
        T = np.diag([x[0], x[0], x[1]])
        if kind == "undrained_triaxial":
            return np.diag([-d_a / 2, -d_a / 2, d_a])

        def radial_rate(d_r):
            return objective_rate(T, x[2], np.diag([d_r, d_r, d_a]), P)[0, 0]

        d_r = brentq(radial_rate, -5 * rate, 5 * rate, xtol=1e-22, rtol=1e-15, maxiter=300)
        return np.diag([d_r, d_r, d_a])

    def rhs(t, x):
        D = stretching(x)
        R = objective_rate(np.diag([x[0], x[0], x[1]]), x[2], D, P)
        return np.array([R[0, 0], R[2, 2], (1 + x[2]) * np.trace(D), D[0, 0], D[2, 2]])

    t_end = eps_max / rate
    ts = np.linspace(0, t_end, n)
    x0 = np.array([-p0, -p0, e0, 0.0, 0.0])
    atol = np.array([1e-10 * p0, 1e-10 * p0, 1e-13, 1e-14, 1e-14])
    sol = solve_ivp(rhs, (0, t_end), x0, method="Radau", t_eval=ts, rtol=rtol, atol=atol)
    assert sol.success, sol.message
    T_r, T_a, e = -sol.y[0], -sol.y[1], sol.y[2]
    return -sol.y[4], np.log((1 + e0) / (1 + e)), T_a - T_r, (T_a + 2 * T_r) / 3
