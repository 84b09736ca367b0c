"""The GSH energy and everything derived from it by automatic differentiation.

`w1` (den2, den4, den5) is the elastic energy density of the elastic strain `u_ij`;
`w2` (n4c) the granular part, carried by the granular entropy `s_g`. The elastic stress
`pi_ij = -dw1/du_ij`, the stiffness `M_ijkl = d^2 w1/du_ij du_kl` and the pressure of
agitated grains `P_T` (n4, den11) are derived here by automatic differentiation; no
stress formula of a particular energy is written by hand (the closed forms live in the
tests).

The integrator's hot path differentiates `w1` as a scalar function of its invariants
`(Delta, u_s^2, rho)` only (`invariant_derivatives`: one gradient and one 3x3 Hessian)
and assembles `pi` and the stiffness in principal axes by the chain rule
(`principal_response`), instead of differentiating through the strain tensor. The full
tensor forms (`w1`, `stiffness_mandel`) stay as the reference the tests compare with.

Signs: GSH convention, `Delta = -u_ll > 0` in compression, `pi` positive in compression.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .params import Params

_SQRT2 = 2.0**0.5


def invariants(u: Array) -> tuple[Array, Array]:
    """`Delta = -u_ll` and `u_s^2 = u*_ij u*_ij` of a 3x3 elastic strain (den2)."""
    tr = jnp.trace(u)
    dev = u - tr / 3.0 * jnp.eye(3, dtype=u.dtype)
    return -tr, jnp.sum(dev * dev)


def B1(rho: ArrayLike, p: Params) -> Array:
    """Density factor `B1 = [(rho - rho*_lp)/(rho_cp - rho)]^n_B` (den4); 0 outside its range."""
    num = rho - p.rho_lp_star
    den = p.rho_cp - rho
    ok = (num > 0) & (den > 0)
    ratio = jnp.where(ok, num / jnp.where(ok, den, 1.0), 1.0)
    # exp(n log x) rather than x**n: its derivatives reuse the value (x**n's recompute a
    # power each), which halves the transcendental work of the integrator's Hessian
    return jnp.where(ok, jnp.exp(p.n_B * jnp.log(ratio)), 0.0)


def C_factor(Delta: Array, us2: Array, rho: ArrayLike, p: Params) -> Array:
    """Cap factor `2C = 1 + tanh[(Delta0 - Delta)/Delta1]`, `Delta0 = k1 rho - k2 u_s^2 - k3`.

    den5: `C = 1` for `Delta << Delta0`, `C = 0` beyond; convexity is lost in between.
    """
    Delta0 = p.k1 * rho - p.k2 * us2 - p.k3
    return 0.5 * (1.0 + jnp.tanh((Delta0 - Delta) / p.Delta1))


# the reference compression of `n_D`: about Delta at 100 kPa with the default energy, so
# that B0 keeps its meaning (the stress at Delta_r) whatever the exponent
DELTA_REF = 2.0e-3


def w1_of_invariants(Delta: Array, us2: Array, rho: ArrayLike, p: Params,
                     use_C: bool = False, exponent: bool = True) -> Array:
    """`w1 = B0 B1 C sqrt(Delta) (2 Delta^2/5 + u_s^2/xi)` (den2, den4, den5); 0 if `Delta <= 0`.

    Generalised to `w1 = B (Delta/Delta_r)^(n_D - 1/2) sqrt(Delta) (Delta^2/(2 + n_D) +
    u_s^2/xi)`: the seed's energy at `n_D = 1/2` (exactly: the factor is `exp(0)`), and
    for any `n_D` the isotropic stress `P = B Delta_r^(1/2 - n_D) Delta^(1 + n_D)`, so the
    stiffness grows as `P^(n_D/(1 + n_D))` (`P^(1/3)`: Hertz; measured sand nearer
    `P^(1/2)` to `P^(2/3)`). Convexity is lost at `u_s/Delta = sqrt(xi/n_D)`, where
    `pi_s/P = 1/sqrt(xi n_D)` is largest (docs/physics.md, "The energy's exponent").

    `exponent=False` drops the factor (the seed's energy, `n_D` not read): the same
    numbers at `n_D = 1/2` without its exp and log, which cost every curve 15-20 %
    (`Terms.exponent`, set from the parameters by `models.params.energy_terms`).
    """
    pos = Delta > 0
    D = jnp.where(pos, Delta, 1.0)
    B = p.B0 * B1(rho, p)
    if use_C:
        B = B * C_factor(D, us2, rho, p)
    if exponent:
        n_D = p.n_D
        B = B * jnp.exp((n_D - 0.5) * jnp.log(D / DELTA_REF))
    else:
        n_D = 0.5
    w = B * jnp.sqrt(D) * (D * D / (2.0 + n_D) + us2 / p.xi)
    return jnp.where(pos, w, 0.0)


def w1(u: Array, rho: ArrayLike, p: Params, use_C: bool = False) -> Array:
    """Elastic energy density `w1 = B sqrt(Delta) (2 Delta^2/5 + u_s^2/xi)` [Pa] (den2).

    Args:
        u: elastic strain, shape (3, 3), GSH signs.
        rho: density [kg/m^3].
        p: parameters.
        use_C: include the cap factor `C` of den5 (else `C = 1`).

    The energy is set to 0 where `Delta <= 0` (grains out of contact); the integrator flags
    such states, and the double `where` keeps gradients finite there.
    """
    return w1_of_invariants(*invariants(u), rho, p, use_C)


def diag_tensor(u_diag: Array) -> Array:
    """A principal (diagonal) strain 3-vector as a 3x3 tensor."""
    return jnp.diag(u_diag)


def w1_diag(u_diag: Array, rho: ArrayLike, p: Params, use_C: bool = False) -> Array:
    """`w1` of the diagonal strain `diag(u_diag)`: principal axes are fixed in element tests.

    Same energy as `w1`, with the invariants taken from the principal values directly (fewer
    operations in the integrator's inner loop; equality is tested).
    """
    Delta, us2, _ = principal_invariants(u_diag)
    return w1_of_invariants(Delta, us2, rho, p, use_C)


def principal_invariants(u_diag: Array) -> tuple[Array, Array, Array]:
    """`Delta = -u_ll`, `u_s^2` and the deviator `u*` of a principal strain (den2)."""
    tr = jnp.sum(u_diag)
    dev = u_diag - tr / 3.0
    return -tr, jnp.sum(dev * dev), dev


def invariant_derivatives(Delta: Array, us2: Array, rho: ArrayLike, p: Params,
                          use_C: bool = False, exponent: bool = True) -> tuple[Array, Array]:
    """Gradient (3,) and Hessian (3, 3) of `w1(Delta, u_s^2, rho)` in its invariants.

    The only derivatives of the energy the integrator takes: first and second order of
    one scalar function of three scalars (forward over reverse mode).
    """
    x = jnp.stack([jnp.asarray(Delta, jnp.float64), jnp.asarray(us2, jnp.float64),
                   jnp.asarray(rho, jnp.float64)])

    def w(x: Array) -> Array:
        return w1_of_invariants(x[0], x[1], x[2], p, use_C, exponent)

    grad = jax.grad(w)
    return grad(x), jax.jacfwd(grad)(x)


class ElasticResponse(NamedTuple):
    """`pi`, the stiffness and the density derivative of `pi` at a principal strain."""

    pi: Array  # principal elastic stresses pi_ii = -dw1/du_ii [Pa], (3,)
    M: Array  # normal block of the stiffness M_iijj = d^2 w1/du_ii du_jj [Pa], (3, 3)
    dpi_drho: Array  # d pi_ii / d rho at fixed u [Pa m^3/kg], (3,)
    G: Array  # shear entries of the Mandel stiffness, 2 dw1/d(u_s^2) [Pa]


def principal_response(u_diag: Array, rho: ArrayLike, p: Params,
                       use_C: bool = False, exponent: bool = True) -> ElasticResponse:
    """`pi`, `M` and `d pi/d rho` from the invariant derivatives (n1, n2; den2).

    With `Delta = -u_ll` and `u_s^2 = u*:u*`, `dDelta/du_ii = -1` and
    `d(u_s^2)/du_ii = 2 u*_ii`, so (subscripts of `w` are derivatives)

        pi_i   = w_D - 2 w_s u*_i
        M_ij   = w_DD - 2 w_Ds (u*_i + u*_j) + 4 w_ss u*_i u*_j + 2 w_s (delta_ij - 1/3)
        G      = 2 w_s        (the shear entries: off-diagonal strains enter only u_s^2)

    valid for any isotropic energy of `(Delta, u_s^2, rho)`.
    """
    Delta, us2, dev = principal_invariants(u_diag)
    g, H = invariant_derivatives(Delta, us2, rho, p, use_C, exponent)
    wD, ws = g[0], g[1]
    pi = wD - 2.0 * ws * dev
    outer = dev[:, None] + dev[None, :]
    M = (H[0, 0] - 2.0 * H[0, 1] * outer + 4.0 * H[1, 1] * dev[:, None] * dev[None, :]
         + 2.0 * ws * (jnp.eye(3) - 1.0 / 3.0))
    return ElasticResponse(pi=pi, M=M, dpi_drho=H[0, 2] - 2.0 * H[1, 2] * dev, G=2.0 * ws)


def elastic_stress(u_diag: Array, rho: ArrayLike, p: Params, use_C: bool = False,
                   exponent: bool = True) -> Array:
    """Principal elastic stresses `pi_ii = -dw1/du_ii` [Pa], shape (3,) (n1 and den2)."""
    Delta, us2, dev = principal_invariants(u_diag)
    g = jax.grad(lambda x: w1_of_invariants(x[0], x[1], rho, p, use_C, exponent))(
        jnp.stack([Delta, us2]))
    return g[0] - 2.0 * g[1] * dev  # as in principal_response, first order only


def stiffness(u_diag: Array, rho: ArrayLike, p: Params, use_C: bool = False) -> Array:
    """Principal block of the stiffness `M_iijj = d^2 w1/du_ii du_jj` [Pa], shape (3, 3) (n2)."""
    return principal_response(u_diag, rho, p, use_C).M


def _mandel_to_tensor(x: Array) -> Array:
    """Mandel 6-vector (11, 22, 33, sqrt2 23, sqrt2 13, sqrt2 12) -> symmetric 3x3 tensor."""
    s = x[3:] / _SQRT2
    return jnp.array([[x[0], s[2], s[1]], [s[2], x[1], s[0]], [s[1], s[0], x[2]]])


def _tensor_to_mandel(u: Array) -> Array:
    return jnp.array(
        [u[0, 0], u[1, 1], u[2, 2], _SQRT2 * u[1, 2], _SQRT2 * u[0, 2], _SQRT2 * u[0, 1]]
    )


def stiffness_mandel(u: Array, rho: ArrayLike, p: Params, use_C: bool = False) -> Array:
    """Full stiffness `d^2 w1/du du` in Mandel (orthonormal) notation, shape (6, 6)."""

    def w(x: Array) -> Array:
        return w1(_mandel_to_tensor(x), rho, p, use_C)

    return jax.hessian(w)(_tensor_to_mandel(u))


def min_stiffness_eigenvalue(u: Array, rho: ArrayLike, p: Params, use_C: bool = False) -> Array:
    """Smallest eigenvalue of the full stiffness [Pa]; `w1` is convex at `u` iff it is > 0.

    The seed codes yield into the energy (section "Yield Surfaces"): beyond the convex
    region no stable elastic solution exists. Accepts a 3x3 tensor or a principal 3-vector.
    """
    u = diag_tensor(u) if u.ndim == 1 else u
    return jnp.linalg.eigvalsh(stiffness_mandel(u, rho, p, use_C))[0]


def _det3(A: Array) -> Array:
    """Determinant of a 3x3 matrix written out (no LU: cheap under `vmap`)."""
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


def _min_eig_sym3(A: Array) -> Array:
    """Smallest eigenvalue of a symmetric 3x3 matrix, closed form (trigonometric method)."""
    q = jnp.trace(A) / 3.0
    p1 = A[0, 1] ** 2 + A[0, 2] ** 2 + A[1, 2] ** 2
    p2 = (A[0, 0] - q) ** 2 + (A[1, 1] - q) ** 2 + (A[2, 2] - q) ** 2 + 2.0 * p1
    pp = jnp.sqrt(p2 / 6.0)
    iso = pp <= 1e-14 * jnp.abs(q)
    Bm = (A - q * jnp.eye(3, dtype=A.dtype)) / jnp.where(iso, 1.0, pp)
    r = jnp.clip(_det3(Bm) / 2.0, -1.0, 1.0)
    phi = jnp.arccos(r) / 3.0
    return jnp.where(iso, q, q + 2.0 * pp * jnp.cos(phi + 2.0 * jnp.pi / 3.0))


def min_stiffness_eigenvalue_principal(u_diag: Array, rho: ArrayLike, p: Params,
                                       use_C: bool = False) -> Array:
    """`min_stiffness_eigenvalue` for a principal (diagonal) strain, without a 6x6 eigensolve.

    For an isotropic energy at a diagonal strain the Mandel stiffness is block diagonal: the
    3x3 normal block and three uncoupled shear entries `G`; the minimum over both is the
    full minimum (checked against `min_stiffness_eigenvalue` in the tests).
    """
    return min_eigenvalue(principal_response(u_diag, rho, p, use_C))


def min_eigenvalue(r: ElasticResponse) -> Array:
    """Smallest eigenvalue of the stiffness assembled in `r` (see `principal_response`)."""
    return jnp.minimum(_min_eig_sym3(r.M), r.G)


def min_eigenvalue_axisymmetric(r: ElasticResponse) -> Array:
    """`min_eigenvalue` when `u_xx = u_yy` (every triaxial state): the normal block then
    has the eigenvalue `M_xx - M_xy = G` along `(1, -1, 0)` and those of the 2x2 block on
    `((1, 1, 0)/sqrt2, (0, 0, 1))`; a square root instead of the cubic's arccos, which
    loses digits near a double root."""
    a, c = r.M[0, 0] + r.M[0, 1], r.M[2, 2]
    b = _SQRT2 * r.M[0, 2]
    lam = 0.5 * (a + c) - jnp.sqrt(0.25 * (a - c) ** 2 + b * b)
    return jnp.minimum(lam, r.G)


def rho_b(rho: ArrayLike, p: Params, a: ArrayLike) -> Array:
    """`rho b(rho)` with `b = b0 (1 - rho/rho_cp)^a` [kg s^2/m^5] (den11)."""
    x = jnp.maximum(1.0 - rho / p.rho_cp, 1e-300)
    return rho * p.b0 * x**a


def w2(s_g: ArrayLike, rho: ArrayLike, p: Params, a: ArrayLike) -> Array:
    """Granular energy `w2 = s_g^2/(2 rho b)` [Pa] (n4c)."""
    return s_g * s_g / (2.0 * rho_b(rho, p, a))


def granular_entropy(T_g: ArrayLike, rho: ArrayLike, p: Params, a: ArrayLike) -> Array:
    """`s_g = rho b T_g`, the inverse of `T_g = dw2/ds_g` (n4c)."""
    return rho_b(rho, p, a) * T_g


def P_T(T_g: ArrayLike, rho: ArrayLike, p: Params, a: ArrayLike) -> Array:
    """Pressure of agitated grains [Pa] from the energy: `P_T = -w2 + rho dw2/drho + s_g dw2/ds_g`.

    This is n4 restricted to `w2` (the Euler relation at constant `s_g v`); for
    `b = b0 (1 - rho/rho_cp)^a` it equals den11. `a = 0` gives `P_T = 0`.
    """
    s_g = granular_entropy(T_g, rho, p, a)
    dw_drho, dw_dsg = jax.grad(w2, argnums=(1, 0))(s_g, rho, p, a)
    return -w2(s_g, rho, p, a) + rho * dw_drho + s_g * dw_dsg
