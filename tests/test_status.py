"""A result carries its status: failures are flagged where they happen, never raised."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import models
from models import Status


def test_yield_is_flagged_with_its_strain(params):
    """Isochoric shear in the seed model leaves the convex region (DESIGN.md section 1)."""
    scene = models.make_scene("undrained_triaxial", 100.0, 0.8, eps_a_max=0.2, n=101)
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.YIELD
    k = int(res.fail_index)
    assert 1 < k < scene.n
    assert float(res.min_eig[k - 1]) > 0
    # held where min_eig crosses zero, interpolated inside the flagged output interval
    assert abs(float(res.min_eig[k])) < 1e-6 * float(res.min_eig[k - 1])
    assert np.all(np.asarray(res.valid)[:k]) and not np.any(np.asarray(res.valid)[k:])
    h = 0.2 / (scene.n - 1)
    assert float(res.eps_a[k - 1]) < float(res.fail_eps_a) < float(res.eps_a[k - 1]) + h
    np.testing.assert_allclose(res.eps_a[k:], res.fail_eps_a)
    # a ten times finer grid puts the crossing within a tenth of the coarse interval
    fine = models.simulate(params, models.make_scene("undrained_triaxial", 100.0, 0.8,
                                                     eps_a_max=0.2, n=1001))
    assert abs(float(fine.fail_eps_a) - float(res.fail_eps_a)) < 0.1 * h
    # up to the flagged point q/p stays within the convexity bound sqrt(3/xi)
    qp = np.asarray(res.q / res.p)[:k]
    assert np.max(qp) <= np.sqrt(3 / float(params.xi)) + 1e-9


def test_close_packing_is_flagged(params):
    """Isotropic compression reaches rho_cp at eps_v = ln(rho_cp/rho0) exactly (strain
    control prescribes the density), where B(rho) diverges (den4)."""
    scene = models.make_scene("isotropic_compression", 100.0, 0.8, eps_a_max=0.2, n=101)
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.CLOSE_PACKING
    k = int(res.fail_index)
    eps_v_cp = np.log(float(params.rho_cp) / float(scene.rho0))
    eps_v = 3 * np.asarray(res.eps_a)  # v = (v_a, v_a, v_a)
    assert eps_v[k] >= eps_v_cp > eps_v[k - 1]
    assert np.all(np.isfinite(np.asarray(res.p)[:k]))


def test_lost_contact_is_flagged(params):
    """Isotropic expansion from 100 kPa: Delta reaches 0 (grains out of contact)."""
    scene = models.make_scene("isotropic_compression", 100.0, 0.8, eps_a_max=0.01, n=101,
                              direction="extension")
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.LOST_CONTACT
    k = int(res.fail_index)
    assert 1 < k < scene.n
    assert float(res.p[k - 1]) < 100e3


def test_an_exponent_the_scene_was_not_built_for_is_named():
    """A scene without the energy's exponent (`Terms.exponent`, the default) reads the seed's
    `sqrt(Delta)`: at `n_D = 1/2` the curve equals the general energy's, with any other
    `n_D` it ends at its first point as `EXPONENT`, finite, instead of returning the seed's
    curve under another energy's name."""
    from dataclasses import replace

    scene = models.make_scene("drained_triaxial", 100.0, 0.8, eps_a_max=0.05, n=21)
    general = scene.with_terms(replace(scene.terms, exponent=True))
    p = models.make_params()
    a, b = models.simulate(p, scene), models.simulate(p, general)
    assert Status(int(a.status)) == Status.OK == Status(int(b.status))
    np.testing.assert_allclose(a.q, b.q, rtol=1e-12)
    np.testing.assert_allclose(a.eps_v, b.eps_v, rtol=1e-12, atol=1e-16)
    other = p._replace(n_D=1.5)
    res = models.simulate(other, scene)
    assert Status(int(res.status)) == Status.EXPONENT and int(res.fail_index) == 0
    assert np.all(np.isfinite(np.asarray(res.q)))
    res = models.simulate(other, general)  # yields early (q/p <= 0.77 at this xi, n_D)
    assert Status(int(res.status)) != Status.EXPONENT and int(res.fail_index) > 1


def test_complete_curve_is_ok_and_finite(params):
    scene = models.make_scene("drained_triaxial", 100.0, 0.8, n=51)
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.OK and int(res.fail_index) == scene.n
    assert np.isnan(float(res.fail_eps_a))
    for x in (res.q, res.p, res.eps_v, res.e, res.T_g):
        assert np.all(np.isfinite(np.asarray(x)))
    # total strains and density agree: eps_v = ln(rho/rho0) is integrated independently
    # of eps_a through mass conservation
    assert float(res.eps_v[-1]) > 0.01


def test_gradient_of_failed_curve_is_finite_under_a_mask(params):
    scene = models.make_scene("undrained_triaxial", 100.0, 0.8, eps_a_max=0.2, n=51)

    def loss(B0):
        r = models.simulate(params._replace(B0=B0), scene)
        return jnp.sum(jnp.where(r.valid, r.q, 0.0) ** 2)

    g = jax.grad(loss)(params.B0)
    assert np.isfinite(float(g))


def _small_heat_capacity():
    return models.make_params({"b0": 1e-7})


def test_dynamic_Tg_yield_is_named_with_its_strain_and_time():
    """Dense, dynamic `T_g`, small heat capacity: the state leaves the convex region
    between two output points; the solve stops there and says yield (not close packing,
    which the state only reaches by stepping across the limit)."""
    scene = models.make_scene("drained_triaxial", 100.0, 0.64, axial_rate=1e-4, eps_a_max=0.1,
                              n=101, terms=models.Terms(Tg="dynamic"))
    res = models.simulate(_small_heat_capacity(), scene)
    assert Status(int(res.status)) == Status.YIELD
    k = int(res.fail_index)
    assert 1 < k < scene.n
    assert float(res.min_eig[k - 1]) > 0
    eps = float(res.fail_eps_a)
    assert float(res.eps_a[k - 1]) < eps <= float(res.eps_a[k - 1]) + 1e-3  # in that interval
    # strain control: eps_a = |v_a| t
    np.testing.assert_allclose(eps, 1e-4 * float(res.fail_t), rtol=1e-9)
    for x in (res.q, res.p, res.eps_a, res.e, res.T_g):
        assert np.all(np.isfinite(np.asarray(x)))


@pytest.mark.parametrize("Tg", ["stationary", "dynamic"])
def test_yield_at_ten_pascal_confinement_is_named(Tg):
    """At 10 Pa the elastic strain is ~1e-6 and the convexity limit lies inside the first
    output interval: yield there, at a finite strain below that interval's end (before,
    the solve stepped across the singular control and said close packing at eps_a = -inf,
    or non-finite)."""
    params = _small_heat_capacity() if Tg == "dynamic" else models.default_params()
    scene = models.make_scene("drained_triaxial", 0.01, 0.64, axial_rate=1e-4, eps_a_max=0.1,
                              n=101, terms=models.Terms(Tg=Tg))
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.YIELD
    assert int(res.fail_index) == 1
    assert 0.0 <= float(res.fail_eps_a) < 1e-3 and 0.0 <= float(res.fail_t) < 10.0
    assert np.all(np.isfinite(np.asarray(res.q)))


def test_state_between_rho_lp_star_and_rho_lp_is_flagged_loose(params):
    """Between rho*_lp and rho_lp B1 is defined but w1 is not jointly convex in
    (rho, Delta) (den4): such a state is flagged `loose` (the CLI refuses it as an initial
    state; `simulate` itself flags it)."""
    lp, lp_star = float(params.rho_lp), float(params.rho_lp_star)
    for rho0, expected in ((0.5 * (lp + lp_star), Status.LOOSE), (lp + 5.0, Status.OK)):
        scene = models.make_scene("drained_triaxial", 100.0, 2650.0 / rho0 - 1.0,
                                  eps_a_max=0.002, n=11)
        res = models.simulate(params, scene)
        assert Status(int(res.status)) == expected
        if expected == Status.LOOSE:
            assert int(res.fail_index) == 0


def _dilating_loose(alpha1: float, n: int = 31):
    """A loose specimen of `alpha1` that dilates to `rho_lp` in drained compression."""
    from models import families

    p = families.make("alpha1", {})._replace(alpha1=alpha1)
    scene = models.make_scene("drained_triaxial", 100.0, 1.0, eps_a_max=0.3, n=n,
                              terms=models.Terms(model="alpha1"))
    return p, models.simulate(p, scene)


def test_dilation_to_loose_packing_is_held_where_density_crosses_rho_lp():
    """The crossing of `rho_lp` is interpolated between output points: the held state's
    density is `rho_lp`, its strain agrees with a 100 times finer grid's, and the held
    values move continuously as the crossing passes an output point (holding the flagged
    point jumped by one output interval there: a step in the likelihood)."""
    p, res = _dilating_loose(95.0)
    assert Status(int(res.status)) == Status.LOOSE
    k = int(res.fail_index)
    assert 1 < k < 31
    rho = 2650.0 / (1.0 + np.asarray(res.e))
    assert rho[k - 1] > float(p.rho_lp)
    np.testing.assert_allclose(rho[k:], float(p.rho_lp), rtol=1e-9)
    _, fine = _dilating_loose(95.0, n=3001)
    assert abs(float(fine.fail_eps_a) - float(res.fail_eps_a)) < 1e-4  # interval: 0.01

    # alpha1 where the crossing passes output point k: bisect between k and k - 1
    lo, hi = 95.0, 120.0  # more alpha1 dilates faster: the crossing comes earlier
    assert int(_dilating_loose(hi)[1].fail_index) < k
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if int(_dilating_loose(mid)[1].fail_index) == k else (lo, mid)
    (_, a), (_, b) = _dilating_loose(lo), _dilating_loose(hi)
    assert int(a.fail_index) == k and int(b.fail_index) == k - 1
    step = abs(float(a.eps_v[k - 1] - a.eps_v[k - 2]))  # one output interval's dilation
    assert step > 1e-3
    for x in ("eps_v", "q", "eps_a"):
        assert abs(float(getattr(a, x)[-1] - getattr(b, x)[-1])) < 1e-6 * max(
            1.0, abs(float(getattr(a, x)[-1]))), x


def test_a_curve_that_dilates_to_loose_packing_is_continued_as_plastic():
    """In the likelihood (`held_curves`), a curve that turns loose after its first point
    is usable, held at the crossing; under `yield_edge = "reject"` it is a failed solve."""
    from models.likelihood import held_curves

    _, res = _dilating_loose(95.0)
    ok, valid, values = held_curves(res, hold_from=0.0)
    assert bool(ok) and bool(np.all(np.asarray(valid)))
    np.testing.assert_allclose(values["eps_v"][-1], res.eps_v[int(res.fail_index)])
    ok, valid, _ = held_curves(res, hold_from=None)
    assert not bool(ok) and not bool(np.any(np.asarray(valid)))

    # the held values' derivative in alpha1 is finite and agrees with central differences
    def held_sum(a1):
        _, r = _dilating_loose(a1)
        _, _, v = held_curves(r)
        return jnp.sum(v["eps_v"]) + jnp.sum(v["q"]) / 1e6

    g = float(jax.grad(held_sum)(95.0))
    fd = (float(held_sum(95.0 + 1e-3)) - float(held_sum(95.0 - 1e-3))) / 2e-3
    assert np.isfinite(g) and abs(g - fd) < 1e-4 * abs(fd), (g, fd)


def _kfs_drained(model: str, values: dict, p0_kpa: float, e0: float, eps_a_max: float):
    """A KFS drained test under `model` at `values` and the KFS jobs' fixed `alpha`,
    `rho_cp`, `rho_lp` (RK4, 5 substeps, 31 points)."""
    p = models.families.make(model, {"alpha": 0.78, "rho_cp": 1580.2, "rho_lp": 1290.2,
                                     **values})
    scene = models.make_scene("drained_triaxial", p0_kpa, e0, eps_a_max=eps_a_max, n=31,
                              terms=models.Terms(model=model))
    return p, scene, models.simulate(p, scene, models.SolverConfig("rk4", substeps=5))


def test_control_converges_at_the_start_of_a_dense_drained_test():
    """Found next to the posterior mode of `kfs-drained-hardening`: at these values
    three warm-started Newton iterations left a correction above the control's
    tolerance in the first output interval of a dense drained test (TMD22, e0 0.735 at
    100 kPa), and the curve failed at its start, a jump of 7.5e3 in the potential that
    the mode sat on. Newton now iterates until converged: the curve is complete, and
    agrees with the cold solve at every output point's control."""
    values = {"B0": 9096616915.501474, "xi": 1.5137312097260842, "lambda": 172.43194099808605,
              "alpha1": 30.300640878392013, "k_c": 8.782572239801299,
              "h_c": 1025844831.2900159, "c_h": 5.900708509500854,
              "lambda1": 12.721326955169692}
    p, scene, res = _kfs_drained("hardening", values, 99.9, 0.7351, 0.2447)
    assert Status(int(res.status)) == Status.OK
    tight = models.simulate(p, scene, models.SolverConfig("rk4", substeps=5, newton_iters=12))
    np.testing.assert_allclose(np.asarray(res.q), np.asarray(tight.q), rtol=1e-9)


def _piecewise_law(scene, E: float, C: float, g: float):
    """A law whose radial stress rate is `E (v_r - v_a) - C |v_r - v_a| - g` (kPa/s)
    and which holds the controlled stress on its target: a kink at `v_r = v_a` like
    GSH's `|v_s|`, with a root `v_a + g / (E - C)` where `E > C` and none where
    `|E| < C` (both slopes fall away from a peak below zero)."""
    target = scene.program.target_and_rate(0.0)[0]
    v_a = float(scene.prescribed_rate(0.0)[1])

    def law(v2, linear):
        d = v2[0] - v_a
        rate = E * d - (0.0 if linear else C) * jnp.abs(d) - g
        return target, jnp.stack([rate, 0.0])

    return law, v_a


@pytest.mark.parametrize("E, C, folds", [(3.0, 1.0, False), (0.5, 2.0, True)])
def test_newton_names_a_control_with_no_rates(E, C, folds):
    """`solve_mixed` says whether its iterates straddled a sign change of the control's
    Jacobian: on a control with a root it converges to the closed form and says no; on
    one whose residual peaks below zero Newton jumps across the kink without converging
    and says so (the integrator then reports `LIMIT`, not a slow `CONTROL`)."""
    from models.control import solve_mixed
    from models.integrate import CONTROL_TOL

    scene = models.make_scene("drained_triaxial", 100.0, 0.8, n=11)
    g = 1e-5
    law, v_a = _piecewise_law(scene, E, C, g)
    v2, step, _, folded = solve_mixed(0.0, scene, law, newton_iters=4)
    assert bool(folded) == folds
    if folds:
        assert float(step) > CONTROL_TOL
    else:
        assert float(step) < 1e-12
        np.testing.assert_allclose(float(v2[0]), v_a + g / (E - C), rtol=1e-12)


def test_a_drained_start_with_no_radial_rate_is_a_limit():
    """A `kfs-joint-lode` prior draw (large `lambda1`, `lambda`) on TMD2: at the
    isotropic start the compaction driven by `|v_s|` outweighs the elastic stiffness,
    and the radial stress falls whatever the radial rate. The curve ends at its first
    point as `LIMIT` (it was `CONTROL`, 'did not converge', before). Independently of
    the control's Jacobian: the radial stress rate by finite differences of the static
    stress along the state rates is negative on a grid of radial rates about `v_a`."""
    from models import energy, rates, transport
    from models.control import elastic_stress_part
    from models.integrate import initial_Delta

    values = {"B0": 7675653321.776189, "xi": 0.6505349485793539, "lambda": 225.16164840263923,
              "lambda1": 98.38658912771183, "alpha1": 7.005724358933259,
              "h_c": 4340593376.579458, "k_c": 4.913940381154454,
              "kappa": 0.2221247276337556}
    p, scene, res = _kfs_drained("lode", values, 100.133, 0.9753, 0.3)
    assert Status(int(res.status)) == Status.LIMIT and int(res.fail_index) == 0
    u = -float(initial_Delta(p, scene)) / 3.0 * jnp.ones(3)
    rho = scene.rho0
    v_a = float(scene.prescribed_rate(0.0)[1])
    dt = 1e-3

    @jax.jit
    @jax.vmap
    def radial_rate(v_r):
        v = jnp.stack([v_r, v_r, v_a])
        du = rates.elastic_strain_rate(u, v, rho, transport.Tg_stationary(v, p), p, scene.terms)
        after = elastic_stress_part(u + dt * du, rho + dt * rates.density_rate(rho, v), p,
                                    scene.terms)
        return (after[0] - elastic_stress_part(u, rho, p, scene.terms)[0]) / dt

    grid = v_a + np.abs(v_a) * np.linspace(-4.0, 4.0, 81)
    assert float(jnp.max(radial_rate(jnp.asarray(grid)))) < 0.0
    assert float(energy.min_eigenvalue_axisymmetric(
        energy.principal_response(u, rho, p, False, False))) > 0  # convex: not a yield


def test_stiffness_estimate_is_exact_on_a_linear_relaxation():
    """On `y' = -r y` the three first RK4 stages give `h r` exactly (the estimate's
    derivation, `integrate.stiffness`); the fast rate of a two-rate system dominates."""
    from models.integrate import stiffness

    def stages(rates, y, h):
        f = lambda z: -rates * z  # noqa: E731
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        return jnp.stack([k1, k2, k3, f(y + h * k3)])

    for r, h in ((3.0, 0.1), (500.0, 0.004), (2.0e4, 1e-4)):
        ks = stages(jnp.array([r]), jnp.array([1.0]), h)
        np.testing.assert_allclose(float(stiffness(ks, h)), r * h, rtol=1e-12)
    ks = stages(jnp.array([1.0, 900.0]), jnp.array([1.0, 1.0]), 0.003)
    assert abs(float(stiffness(ks, 0.003)) - 2.7) < 0.01
    assert float(stiffness(stages(jnp.array([1.0]), jnp.array([1e-12]), 0.1), 0.1)) == 0.0


# the medians of the passing kfs-undrained-both-lode_hardening run (reports/kfs), with the
# job's fixed values: its held-out TMU11 (loose, extension at 200 kPa) liquefies
_TMU11_PARAMS = {"alpha": 0.78, "rho_cp": 1580.2, "rho_lp": 1290.2, "B0": 2.0186e10,
                 "xi": 4.0287, "lambda": 68.456, "lambda1": 15.780, "alpha1": 1.8802,
                 "k_c": 60.87, "h_c": 3.10e11, "kappa": 0.2436, "c_h": 11.43}


def _liquefying(solver=None):
    from models import families

    p = families.make("lode_hardening", _TMU11_PARAMS)
    scene = models.make_scene("undrained_triaxial", 199.937, 0.964, eps_a_max=0.2325, n=31,
                              direction="extension", terms=models.Terms(model="lode_hardening"))
    return scene, models.simulate(p, scene, solver)


def test_liquefaction_past_rk4s_stability_limit_is_flagged_stiff_and_held():
    """As p' falls the friction variants' rates grow as 1/Delta; the default RK4 step
    passes its stability limit at a few kPa. Before the check it went on with status OK
    to p' of 50 GPa. Now the curve stops there as `STIFF`, with finite values that agree
    with 100 times finer steps up to that point; the finer steps flag it later, at a
    lower p' (liquefaction, p' -> 0); the likelihood holds the curve (p' below a tenth of
    its start)."""
    from models.integrate import SolverConfig
    from models.likelihood import held_curves

    _, res = _liquefying()
    assert Status(int(res.status)) == Status.STIFF
    p, q = np.asarray(res.p), np.asarray(res.q)
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(q))
    assert p.max() <= p[0] * (1 + 1e-9) and np.all(np.abs(q) < 100e3)
    k = int(res.fail_index)
    assert 3 <= k < 31 and -0.2325 < float(res.fail_eps_a) < -0.01
    assert p[k] < 0.05 * p[0]
    _, fine = _liquefying(SolverConfig("rk4", substeps=400))
    pf = np.asarray(fine.p)
    np.testing.assert_allclose(p[:k], pf[:k], rtol=0, atol=0.01 * p[0])  # 1 % of p0
    assert Status(int(fine.status)) == Status.STIFF
    assert float(fine.fail_eps_a) < float(res.fail_eps_a) and pf[-1] < 0.01 * p[k]
    ok, valid, values = held_curves(res)
    assert bool(ok) and bool(np.all(np.asarray(valid)))
    assert float(values["p"][-1]) <= 0.1 * p[0]  # liquefied
    assert not bool(held_curves(res, hold_from=None)[0])


@pytest.mark.slow
def test_liquefaction_goes_on_to_zero_mean_stress_in_an_implicit_solution():
    """The held value is the exact solution's direction: Kvaerno5 at rtol 1e-7 (adaptive,
    stable for any relaxation rate) on the same test reaches p' = q = 0 and stays."""
    from models.integrate import SolverConfig

    _, res = _liquefying()
    _, ref = _liquefying(SolverConfig("kvaerno5", rtol=1e-7, atol=1e-10))
    k = int(res.fail_index)
    pr = np.asarray(ref.p)
    assert Status(int(ref.status)) == Status.OK
    np.testing.assert_allclose(np.asarray(res.p)[:k], pr[:k], rtol=0, atol=0.01 * pr[0])
    assert np.all(pr[k + 2:] < 1.0) and np.all(np.abs(np.asarray(ref.q)[k + 2:]) < 1.0)
    assert float(res.p[-1]) - pr[-1] < 0.05 * pr[0]


def test_a_step_across_the_yield_edge_at_low_mean_stress_is_not_passed_as_ok():
    """A prior draw of kfs-undrained-hardening (loose-ish TMU1, a stiff relaxation): p'
    falls to 24 kPa and the energy's yield edge comes within one output interval. A step
    of RK4 crossed it unseen (the control's determinant changed sign twice) and went on
    to q of 74 MPa with status OK. Now that step, whose stages disagree (RK4's result and
    the midpoint rule's differ by more than `MAX_STEP_CHANGE`), fails as `STIFF`, at the
    output point where RK4 with 64 substeps also
    stops, with the same largest q (4.05 kPa; Kvaerno5 at rtol 1e-7 yields there too)."""
    from models import families
    from models.integrate import SolverConfig

    p = families.make("hardening", {
        "alpha": 0.78, "rho_cp": 1580.2, "rho_lp": 1290.2, "B0": 2.16e9, "xi": 2.25,
        "lambda": 559.0, "lambda1": 108.0, "alpha1": 8.34, "k_c": 1.62, "h_c": 1e10,
        "c_h": 9.48})
    scene = models.make_scene("undrained_triaxial", 100.541, 0.828, eps_a_max=0.0725, n=31,
                              terms=models.Terms(model="hardening"))
    res = models.simulate(p, scene)
    ref = models.simulate(p, scene, SolverConfig("rk4", substeps=64))
    assert Status(int(res.status)) == Status.STIFF
    assert Status(int(ref.status)) in (Status.STIFF, Status.YIELD)
    assert int(res.fail_index) == int(ref.fail_index) == 2
    qmax, qref = (float(jnp.max(jnp.abs(r.q))) for r in (res, ref))
    assert abs(qmax - qref) < 0.02 * qref and qref < 10e3
