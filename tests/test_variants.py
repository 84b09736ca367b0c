"""Every GSH variant (models/variants/): energy consistency, an independent reference
integration, finite-difference gradients, and the mechanism each one claims."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import models
from models import energy, families, rates
from models.params import energy_terms
from models.terms import Terms
from models.variants import VARIANTS

from . import reference

NEW = ("friction", "critical", "lode", "hardening", "lode_hardening", "lode_dilatancy",
       "lode_saturation", "lode_volume", "hardening_nD", "lode_saturation_nD")
# alpha1 of O(10) makes its term matter (u* ~ 1e-3); k_c, kappa at their defaults; the
# energy's exponent away from the seed's 1/2 where a variant frees it (1 for lode_saturation's
# dense drained test: q/p <= sqrt(3/(2 xi n_D)) is 0.77 at 1.5, which it passes)
VALUES = {"alpha1": 12.0}
MODEL_VALUES = {"hardening_nD": {"n_D": 1.5}, "lode_saturation_nD": {"n_D": 1.0},
                "hardening_nD_stable": {"n_D": 1.5}}
REDUCED = dict(Tg="stationary", P_T=False, viscous=False)


def _terms(model, **kw):
    """The scene's terms, with the energy's as the parameters need them (as a job sets them)."""
    return Terms(model=model, **energy_terms(MODEL_VALUES.get(model, {})), **kw)


def _params(model, **extra):
    values = {} if model == "seed" else {**VALUES, **MODEL_VALUES.get(model, {})}
    return families.make(model, {**values, **extra})


def _random_states(rng, k=40):
    """Principal elastic strains, densities and T_g inside the convex region."""
    Delta = rng.uniform(5e-4, 6e-3, k)
    ratio = rng.uniform(-0.8, 0.8, k)  # u_s/Delta, compression and extension
    d = ratio * Delta * np.sqrt(1.5)  # u_r - u_a, with u_s^2 = 2 d^2/3
    u_r = -Delta / 3 + d / 3
    u_a = -Delta / 3 - 2 * d / 3
    rho = rng.uniform(1300.0, 1600.0, k)
    T_g = rng.uniform(1e-9, 1e-6, k)
    return np.stack([u_r, u_r, u_a], 1), rho, T_g


@pytest.mark.parametrize("model", list(VARIANTS))
def test_energy_balance_pointwise(model):
    """`sigma_added : v = pi : (d_t u)_added` for any `v` (reciprocity), and the dissipation
    `pi : (d_t u - d_t u_reversible) >= 0` (the relaxation rates are non-negative)."""
    p = _params(model)
    terms = _terms(model, **REDUCED)
    variant = VARIANTS[model]
    rng = np.random.default_rng(3)
    U, R, T = _random_states(rng)
    for u, rho, T_g in zip(U, R, T, strict=True):
        u = jnp.asarray(u)
        pi = energy.elastic_stress(u, rho, p)
        v = jnp.asarray(rng.normal(size=3)) * 1e-5
        work = float(jnp.dot(variant.stress(u, pi, rho, p), v))
        stored = float(jnp.dot(pi, variant.strain_rate(u, v, rho, p)))
        assert work == pytest.approx(stored, rel=1e-10, abs=1e-30)
        du = rates.elastic_strain_rate(u, v, rho, T_g, p, terms)
        du_rev = rates.elastic_strain_rate(u, v, rho, 0.0, p, terms)
        dissipation = float(jnp.dot(pi, du - du_rev))
        assert dissipation > 0.0  # T_g > 0 and a compressed state: relaxation dissipates


@pytest.mark.parametrize("model", ["alpha1", *NEW])
@pytest.mark.parametrize(("kind", "p0", "e0", "direction"), [
    ("drained_triaxial", 100.0, 0.75, "compression"),
    ("drained_triaxial", 300.0, 0.90, "extension"),
    ("undrained_triaxial", 200.0, 0.80, "compression"),
])
def test_agrees_with_reference_integration(model, kind, p0, e0, direction):
    """The JAX integrator against the NumPy/SciPy reference written from the docstrings."""
    p = _params(model)
    n, eps_max = 31, (0.08 if kind == "drained_triaxial" else 0.01)
    eps_a, eps_v, q = reference.run(p.to_dict(), kind, p0 * 1e3, e0, 2650.0, 1e-5, eps_max,
                                    n, variant=model, direction=direction)
    assert np.max(np.abs(q)) > 0.3 * p0 * 1e3  # a curve that developed shear
    scene = models.make_scene(kind, p0, e0, axial_rate=1e-5, eps_a_max=eps_max, n=n,
                              direction=direction, terms=_terms(model, **REDUCED))
    res = models.simulate(p, scene, models.SolverConfig("rk4", substeps=16))
    assert models.Status(int(res.status)) == models.Status.OK
    np.testing.assert_allclose(np.abs(np.asarray(res.eps_a)), np.abs(eps_a), atol=1e-12)
    err_q = np.max(np.abs(np.abs(np.asarray(res.q)) - np.abs(q))) / np.max(np.abs(q))
    err_v = np.max(np.abs(np.asarray(res.eps_v) - eps_v))
    assert err_q <= 1e-6, err_q
    assert err_v <= 1e-8, err_v


@pytest.mark.parametrize(("model", "names"), [("friction", ("lambda1", "alpha1")),
                                              ("critical", ("k_c", "h_c", "n_c")),
                                              ("lode", ("kappa", "k_c")),
                                              ("hardening", ("c_h", "lambda")),
                                              ("lode_hardening", ("kappa", "c_h")),
                                              ("lode_dilatancy", ("kappa", "alpha1")),
                                              ("lode_saturation", ("psi_s", "k_c")),
                                              ("lode_volume", ("kappa", "lambda1")),
                                              ("hardening_nD", ("n_D", "c_h")),
                                              ("lode_saturation_nD", ("n_D", "psi_s"))])
def test_gradient_of_own_parameters_matches_finite_differences(model, names):
    p = _params(model)
    scene = models.make_scene("drained_triaxial", 150.0, 0.8, eps_a_max=0.1, n=21,
                              terms=_terms(model))

    def loss(x):
        r = models.simulate(p.with_values(dict(zip(names, x, strict=True))), scene)
        return jnp.sum(r.q[1:] / 1e5) + 100.0 * jnp.sum(r.eps_v)

    x0 = jnp.array([float(p.value(n)) for n in names])
    value_and_grad = jax.jit(jax.value_and_grad(loss))
    g = np.asarray(value_and_grad(x0)[1])
    for i, name in enumerate(names):
        h = 1e-5 * float(x0[i])
        step = jnp.zeros_like(x0).at[i].set(h)
        fd = (float(value_and_grad(x0 + step)[0]) - float(value_and_grad(x0 - step)[0])) / (2 * h)
        assert abs(g[i]) > 0 and g[i] == pytest.approx(fd, rel=1e-5), name


def _drained(model, p0, e0, direction="compression", eps_max=0.25, **extra):
    scene = models.make_scene("drained_triaxial", p0, e0, eps_a_max=eps_max, n=101,
                              direction=direction, terms=_terms(model))
    r = models.simulate(_params(model, **extra), scene)
    assert models.Status(int(r.status)) == models.Status.OK
    return r


def test_friction_steady_stress_ratio_does_not_depend_on_pressure():
    """[derived in models/variants/friction.py]; `alpha1`'s ratio falls with pressure."""
    runs = {(m, p0): _drained(m, p0, 0.9, alpha1=30.0)
            for m in ("alpha1", "friction") for p0 in (50.0, 400.0)}
    ratio = {m: [float(runs[m, p0].q[-1] / runs[m, p0].p[-1]) for p0 in (50.0, 400.0)]
             for m in ("alpha1", "friction")}
    assert ratio["friction"][0] == pytest.approx(ratio["friction"][1], rel=0.02)
    assert ratio["alpha1"][1] < 0.9 * ratio["alpha1"][0]


def test_critical_state_in_volume_peak_and_softening():
    """Dense dilates with a peak and softening, loose contracts first; the volume rate dies
    out and both end near one critical strength. Without the psi term (k_c -> 0): no peak."""
    runs = {e0: _drained("critical", 100.0, e0, eps_max=0.4, alpha1=30.0, k_c=3.0)
            for e0 in (0.66, 1.05)}
    dense, loose = (np.asarray(runs[e].eps_v) for e in (0.66, 1.05))
    q_dense, q_loose = (np.asarray(runs[e].q) for e in (0.66, 1.05))
    assert dense[-1] < -0.05 and loose.max() > 0.003  # eps_v > 0 is compaction
    rate = np.diff(dense) / np.diff(np.asarray(runs[0.66].eps_a))
    assert rate[-1] < 0 and abs(rate[-1]) < 0.3 * np.max(np.abs(rate))  # dilation dies out
    assert q_dense.max() > 1.3 * q_dense[-1]  # peak, then softening
    assert q_dense.max() > 1.5 * q_loose.max()
    assert q_dense[-1] == pytest.approx(q_loose[-1], rel=0.3)
    flat = np.asarray(_drained("critical", 100.0, 0.66, eps_max=0.4, alpha1=30.0,
                               k_c=1e-6).q)
    assert flat.max() < 1.02 * flat[-1]


@pytest.mark.parametrize(("model", "base_model"), [("lode", "critical"),
                                                   ("lode_hardening", "hardening")])
def test_lode_extension_weaker_than_compression(model, base_model):
    """Steady stress ratio in extension / compression ~ (1-kappa)/(1+kappa); without the
    Lode factor (`critical`, `hardening`) the ratios are nearly equal."""
    def ratio(model, direction, **extra):
        r = _drained(model, 100.0, 0.8, direction, **extra)
        return abs(float(r.q[-1] / r.p[-1]))

    kappa = 0.2
    ext = ratio(model, "extension", kappa=kappa) / ratio(model, "compression", kappa=kappa)
    base = ratio(base_model, "extension") / ratio(base_model, "compression")
    assert ext < 0.9 * base
    assert ext / base == pytest.approx((1 - kappa) / (1 + kappa), rel=0.25)


def test_variant_parameters_registered_and_checked():
    assert set(families.registry("lode")) >= {"k_c", "h_c", "n_c", "kappa"}
    assert "kappa" not in families.registry("critical")
    with pytest.raises(models.ParamError, match="kappa"):
        families.make("lode", {"kappa": 1.5})
    with pytest.raises(models.ParamError, match="unknown parameter 'kappa'"):
        families.make("critical", {"kappa": 0.1})
    p = families.make("lode", {"kappa": 0.3})
    assert p.to_dict()["kappa"] == pytest.approx(0.3)
    assert float(p.with_values({"k_c": 2.0}).value("k_c")) == 2.0


def _steady_shear(p, Delta, sign, g):
    """Isochoric shear along `u*` at `u_s = u_c/g` (`u_c` of `friction`, f = sqrt(eta1/
    gamma1)): the principal `u` and `v`; `sign` +1 compression (u_a most negative)."""
    f = np.sqrt(p.eta1 / p.gamma1)
    u_c = (1 - p.alpha) * Delta / (p.lambda_ * f * 2e-3)
    n = sign * np.array([1.0, 1.0, -2.0]) / np.sqrt(6.0)  # unit deviator
    return jnp.asarray(-Delta / 3 + (u_c / g) * n), jnp.asarray(1e-5 * n)


@pytest.mark.parametrize(("model", "kappa", "sign"), [("hardening", 0.0, 1.0),
                                                     ("lode_hardening", 0.25, 1.0),
                                                     ("lode_hardening", 0.25, -1.0)])
def test_hardening_shear_law_closed_form(model, kappa, sign):
    """Pure shear along `u*` at the quasi-static `T_g = f v_s` (`gamma0 = 0`, so n9 gives
    `f = sqrt(eta1/gamma1)` exactly): `d u_s/dt = (1-alpha) v_s (1 - x')/(1 + c_h x')`,
    `x' = g u_s/u_c`, `g = 1 + kappa s`, `s = -1` in compression and `+1` in extension
    [derived in models/variants/hardening.py, lode_hardening.py]; `c_h = 0` is
    `critical` (`lode`)."""
    from models.variants.hardening import shear_over_steady

    rng = np.random.default_rng(5)
    g = 1.0 - sign * kappa  # sign +1: compression (u* ~ (1, 1, -2) with u_a most negative)
    for c_h in (0.0, 3.0):
        extra = {"c_h": c_h, **({"kappa": kappa} if model != "hardening" else {})}
        p = _params(model, gamma0=0.0, **extra)
        terms = _terms(model, **REDUCED)
        for x_want in rng.uniform(0.05, 1.5, 8):
            u, v = _steady_shear(p, rng.uniform(1e-3, 4e-3), sign, 1.0 / x_want)
            assert float(shear_over_steady(u, p)) == pytest.approx(x_want, rel=1e-9)
            n = np.asarray(v) / 1e-5  # v_ll = 0, v_s = 1e-5
            T_g = float(models.transport.Tg_stationary(v, p))
            du = rates.elastic_strain_rate(u, v, 1500.0, T_g, p, terms)
            dus = float(jnp.dot(du, n))  # d u_s/dt along u*
            xg = g * x_want
            want = float((1 - p.alpha) * 1e-5 * (1 - xg) / (1 + c_h * xg))
            # s is regularised at u_s^2 + (1e-4 Delta)^2 (lode.py): ~1e-8 off -1 or +1 here
            rel = 1e-9 if kappa == 0 else 1e-7
            assert dus == pytest.approx(want, rel=rel, abs=rel * 1e-5)


def test_hardening_keeps_the_critical_state_reached_later():
    """Same end stress ratio as `critical`, 90 % of the peak at a larger strain."""
    def run(model, e0, **extra):
        scene = models.make_scene("drained_triaxial", 100.0, e0, eps_a_max=0.6, n=301,
                                  terms=_terms(model))
        r = models.simulate(_params(model, alpha1=30.0, **extra), scene)
        assert models.Status(int(r.status)) == models.Status.OK
        q = np.asarray(r.q)
        return q[-1] / float(r.p[-1]), float(r.eps_a[np.argmax(q >= 0.9 * q.max())])

    for e0 in (0.66, 0.95):
        ratio_c, eps_c = run("critical", e0)
        ratio_h, eps_h = run("hardening", e0, c_h=3.0)
        assert ratio_h == pytest.approx(ratio_c, rel=0.03)
        assert eps_h > 1.5 * eps_c


@pytest.mark.parametrize("model, extra", [("hardening_nD_stable", {}),
                                          ("lode_saturation_nD_stable",
                                           {"kappa": 0.15, "psi_s": 0.3})])
def test_a_critical_state_inside_the_convex_region_is_reached_without_yield(model, extra):
    """[derived, models/variants/hardening_nd_stable.py, lode_saturation_nd_stable.py]
    Drained shear to `eps_a = 0.5` ends OK when the convexity edge `sqrt(xi/n_D)` lies 3 %
    beyond the steady `u_s/Delta` of compression, `x_c = (1-alpha)/(lambda Delta_r f
    (1-kappa))` (written out here; `kappa` = 0 without a Lode factor), loose at 100 kPa and
    dense at 300 kPa; 3 % short of it, both yield, the loose one first. With `kappa` = 0.15
    an edge 3 % beyond `friction`'s `x_c` alone would lie 12 % short of compression's.
    Values near the joint KFS posterior of `hardening_nD` (reports/kfs/kfs-joint-hardening_nD),
    where the margin's 5 % quantile is 0.05."""
    values = {"B0": 3.0e9, "lambda": 145.0, "lambda1": 22.6, "alpha1": 88.5, "k_c": 4.4,
              "h_c": 1.0e8, "c_h": 14.8, "n_D": 2.27, **extra}
    # alpha = 0.78, eta1 = gamma1
    x_c = (1.0 - 0.78) / (145.0 * 2e-3 * 1.0) / (1.0 - extra.get("kappa", 0.0))
    terms = Terms(model=model, **energy_terms({"n_D": 2.27}))
    yields = []
    for margin in (0.03, -0.03):
        xi = 2.27 * (x_c * (1.0 + margin)) ** 2
        p = _params(model, **values, xi=xi)
        assert float(p.eta1) == float(p.gamma1) and float(p.alpha) == 0.78
        for e0, p0 in ((0.97, 100.0), (0.75, 300.0)):
            scene = models.make_scene("drained_triaxial", p0, e0, eps_a_max=0.5, n=51,
                                      terms=terms)
            r = models.simulate(p, scene)
            status = models.Status(int(r.status))
            if margin > 0:
                assert status == models.Status.OK, (e0, p0)
            else:
                assert status == models.Status.YIELD, (e0, p0)
                yields.append(float(r.fail_eps_a))
    assert 0.0 < yields[0] < yields[1] < 0.5


def test_triaxial_compression_sees_lambda_times_one_minus_kappa_only():
    """[derived, models/variants/lode_saturation_nd_stable.py] In triaxial compression the
    Lode measure of `u*` is -1 from the first step on, so the Lode factor is `g = 1 - kappa`
    throughout, and `lode_hardening`'s `1/tau ~ lambda g` and `g u_s/u_c ~ lambda g u_s` read
    `lambda (1 - kappa)` alone: two parameter sets with the same product give the same
    drained compression curve (to 1e-5: `s` reaches -1 within its regularisation, 1e-4
    `Delta`), one with `kappa` alone changed another. Compression tests alone (the joint
    KFS set fits no extension test) leave `kappa` to its prior."""
    model = "lode_hardening"
    scene = models.make_scene("drained_triaxial", 100.0, 0.9, eps_a_max=0.2, n=21,
                              terms=_terms(model))
    curves = []
    for lam, kappa in ((114.0, 0.15), (114.0 * 0.85 / 0.6, 0.4), (114.0, 0.4)):
        r = models.simulate(_params(model, **{"lambda": lam, "kappa": kappa}), scene)
        assert models.Status(int(r.status)) == models.Status.OK
        curves.append(np.concatenate([np.asarray(r.q), np.asarray(r.eps_v) * 1e5]))
    scale = np.max(np.abs(curves[0]))
    assert np.max(np.abs(curves[1] - curves[0])) < 1e-5 * scale
    assert np.max(np.abs(curves[2] - curves[0])) > 1e-2 * scale


# lode_saturation(_nD) share lode_hardening's relaxation, so three cases cover the paths
@pytest.mark.parametrize("model", ["lode", "lode_hardening", "lode_saturation_nD_stable"])
def test_kappa_alone_moves_no_compression_curve_in_its_sampling_coordinates(model):
    """[derived, models/variants/lode.py, LODE_COORDINATES] In the Lode variants' sampling
    coordinates (`lambda` as `log(lambda (1-kappa))`, `lambda1` relative to that product;
    `xi` as the margin over compression's steady state in `lode_saturation_nD_stable`) a
    step in `logit kappa` alone leaves a drained compression curve as it was (to 1e-5, as
    above). With `lambda1` relative to `lambda`, as they sampled it before, the same step
    moves `lambda1` with `lambda` and the curve with it: the ridge the joint KFS run met."""
    from models.likelihood import ModelSpec, Prior, constrain, to_coordinate, with_values

    base = _params(model, kappa=0.15)
    values = base.to_dict()
    free = ("lambda", "lambda1", "kappa", "xi")
    spec = ModelSpec(free=free, priors={n: Prior(0.0, 1.0) for n in free}, model=model)
    z0 = {n: jnp.asarray(to_coordinate(n, values[n], free, values, model)) for n in free}
    z1 = {**z0, "kappa": z0["kappa"] + 0.8}  # kappa 0.15 -> 0.28
    scene = models.make_scene("drained_triaxial", 100.0, 0.9, eps_a_max=0.2, n=21,
                              terms=_terms(model))

    def curve(vals):
        r = models.simulate(with_values(base, vals), scene)
        assert models.Status(int(r.status)) == models.Status.OK
        return np.concatenate([np.asarray(r.q), np.asarray(r.eps_v) * 1e5])

    v0, v1 = constrain(spec, z0, base), constrain(spec, z1, base)
    assert float(v1["kappa"]) == pytest.approx(0.28, abs=0.01)
    c0 = curve(v0)
    scale = np.max(np.abs(c0))
    assert np.max(np.abs(curve(v1) - c0)) < 1e-5 * scale
    as_ratio_to_lambda = {**v1, "lambda1": v1["lambda"] * values["lambda1"] / values["lambda"]}
    assert np.max(np.abs(curve(as_ratio_to_lambda) - c0)) > 1e-3 * scale


@pytest.mark.parametrize("model", ["lode_hardening", "lode_dilatancy"])
def test_steady_dilatancy_and_direction(model):
    """At the steady shear strain `u_s = u_c/g` of each direction, the dilatancy term
    `tr(d_t u)_added = -a u*:v*` of `lode_dilatancy` (`a ~ g`) is the same in compression
    and extension, so is its neutral `psi*`: one critical density line; `lode_hardening`'s
    (`a` direction-blind) is `(1-kappa)/(1+kappa)` times smaller in extension
    [derived in models/variants/lode_dilatancy.py]."""
    kappa = 0.25
    p = _params(model, kappa=kappa, gamma0=0.0)
    variant = VARIANTS[model]
    rng = np.random.default_rng(11)
    for _ in range(5):
        Delta, rho = rng.uniform(1e-3, 4e-3), rng.uniform(1350.0, 1550.0)
        dil = {}
        for sign in (1.0, -1.0):  # +1: compression (u_a most negative), -1: extension
            u, v = _steady_shear(p, Delta, sign, 1.0 - sign * kappa)
            dil[sign] = float(jnp.sum(variant.strain_rate(u, v, rho, p)))
        assert dil[1.0] < 0.0  # dilatancy: the elastic compression grows
        want = 1.0 if model == "lode_dilatancy" else (1 - kappa) / (1 + kappa)
        # s is regularised at u_s^2 + (1e-4 Delta)^2 (lode.py): ~1e-8 off -1 or +1 here
        assert dil[-1.0] / dil[1.0] == pytest.approx(want, rel=1e-6)


def test_saturation_bounds_the_dense_dilatancy():
    """`lode_saturation` [derived in its module]: with `psi_s` far above every `|psi|` the
    curves are `lode_hardening`'s; with `psi_s` small the dilatancy of dense states no
    longer grows with density, so the peak strength of a denser specimen grows much less
    than with the linear law."""
    def peak(model, e0, **extra):
        r = _drained(model, 100.0, e0, eps_max=0.3, alpha1=30.0, k_c=3.0, **extra)
        return float(np.max(np.asarray(r.q))), r

    far = {e0: peak("lode_saturation", e0, psi_s=1e3)[1] for e0 in (0.70, 0.85)}
    for e0, r in far.items():
        ref = peak("lode_hardening", e0)[1]
        np.testing.assert_allclose(np.asarray(r.q), np.asarray(ref.q), rtol=1e-5)
    linear = peak("lode_hardening", 0.70)[0] - peak("lode_hardening", 0.85)[0]
    bounded = (peak("lode_saturation", 0.70, psi_s=0.1)[0]
               - peak("lode_saturation", 0.85, psi_s=0.1)[0])
    assert linear > 50e3 and abs(bounded) < 0.2 * linear, (linear, bounded)  # 105, -2 kPa


def test_lode_volume_one_neutral_line():
    """`lode_volume` [derived in its module]: at each direction's steady `u_s = u_c/g`
    under isochoric shear, `d_t Delta` (dilatancy minus volumetric relaxation) in
    extension is `(1-kappa)/(1+kappa)` times that in compression at any `Delta`, `rho`,
    whatever its sign: one neutral line, a smaller rate beyond it. In `lode_hardening`
    the two have opposite signs at some states (the loose TMU11 case)."""
    kappa = 0.25
    rng = np.random.default_rng(13)
    signs = {}
    for model in ("lode_volume", "lode_hardening"):
        p = _params(model, kappa=kappa, gamma0=0.0, k_c=3.0)
        terms = _terms(model, **REDUCED)
        signs[model] = []
        for _ in range(12):
            Delta, rho = rng.uniform(1e-3, 4e-3), rng.uniform(1300.0, 1600.0)
            rate = {}
            for sign in (1.0, -1.0):  # +1 compression, -1 extension
                u, v = _steady_shear(p, Delta, sign, 1.0 - sign * kappa)
                T_g = float(models.transport.Tg_stationary(v, p))
                du = rates.elastic_strain_rate(u, v, rho, T_g, p, terms)
                rate[sign] = -float(jnp.sum(du))  # d_t Delta
            signs[model].append(np.sign(rate[1.0]) != np.sign(rate[-1.0]))
            if model == "lode_volume":
                assert rate[-1.0] / rate[1.0] == pytest.approx((1 - kappa) / (1 + kappa),
                                                               rel=1e-6)
    assert not any(signs["lode_volume"]) and any(signs["lode_hardening"])
