"""scripts/kfs_margin_prior.py: draws of one prior reweighted to another, against closed
forms (normal quantiles), and its reliability flag where the weights' tail is heavy."""

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("kfs_margin_prior",
                                                  ROOT / "scripts" / "kfs_margin_prior.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _log_normal(x, s):
    return -0.5 * (x / s) ** 2 - np.log(s)


def test_reweighting_a_normal_to_a_wider_one_gives_its_quantiles():
    """N(0, 1) draws reweighted to N(0, 1.2): 5 / 50 / 95 % at -1.974, 0, 1.974 (1.645 x
    1.2); the weights `exp(x^2 (1 - 1/s^2)/2)` have the tail index `k = 1 - 1/s^2`, 0.31
    here: finite variance, reliable."""
    mod = _script()
    x = np.random.default_rng(1).normal(size=20000)
    q, k = mod.reweighted_quantiles(x, _log_normal(x, 1.2) - _log_normal(x, 1.0),
                                    (0.05, 0.5, 0.95))
    assert np.allclose(q, [-1.974, 0.0, 1.974], atol=0.06)
    assert abs(k - (1 - 1 / 1.2**2)) < 0.1 and k < mod.K_RELIABLE


def test_reweighting_to_a_much_wider_prior_is_flagged():
    """To N(0, 3): tail index `1 - 1/9 = 0.89`, beyond 0.7: flagged as not reliable."""
    mod = _script()
    x = np.random.default_rng(2).normal(size=20000)
    _, k = mod.reweighted_quantiles(x, _log_normal(x, 3.0) - _log_normal(x, 1.0), (0.5,))
    assert k > mod.K_RELIABLE
