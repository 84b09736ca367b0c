"""The parameter registry: defaults, bounds, unknown keys, the C switch."""

import pytest

import models
from models.params import REGISTRY, ParamError, energy_terms, field_of, has_cap, make_params


def test_defaults_fill_omitted_names():
    p = make_params({"B0": 1e9})
    assert float(p.B0) == 1e9
    assert float(p.n_B) == 0.15 and float(p.a) == 0.1 and float(p.alpha1) == 0.0
    assert set(p.to_dict()) == set(REGISTRY)


def test_lambda_key_maps_to_field():
    p = make_params({"lambda": 50.0})
    assert float(p.lambda_) == 50.0 and field_of("lambda") == "lambda_"
    assert p.to_dict()["lambda"] == 50.0


@pytest.mark.parametrize(("values", "needle"), [
    ({"bogus": 1.0}, "unknown parameter 'bogus'"),
    ({"alpha": 1.0}, "'alpha'"),
    ({"alpha": -0.1}, "'alpha'"),
    ({"B0": 0.0}, "'B0'"),
    ({"eta1": float("nan")}, "finite"),
    ({"xi": "soft"}, "number"),
    ({"rho_lp": 1600.0, "rho_cp": 1500.0}, "rho_lp"),
])
def test_bad_values_name_the_parameter(values, needle):
    with pytest.raises(ParamError, match=needle):
        make_params(values)


def test_cap_used_only_when_all_four_are_given():
    full = {"k1": 1e-5, "k2": 0.0, "k3": 0.0, "Delta1": 1e-4}
    assert has_cap(full)
    assert not has_cap({k: v for k, v in full.items() if k != "k3"})
    with pytest.raises(ParamError, match="Delta1"):
        make_params({**full, "Delta1": 0.0})


def test_energy_terms_follow_the_parameters():
    """The cap where all four of its parameters are given; the exponent where `n_D` is free
    or given other than 1/2 (a prior counts only through `free`)."""
    cap = {"k1": 1e-5, "k2": 0.0, "k3": 0.0, "Delta1": 1e-4}
    assert energy_terms({}) == {"cap": False, "exponent": False}
    assert energy_terms(cap) == {"cap": True, "exponent": False}
    assert energy_terms({"n_D": 0.5}) == {"cap": False, "exponent": False}
    assert energy_terms({"n_D": 2.0})["exponent"]
    assert energy_terms({"n_D": {"loc": 0.5, "scale": 1.0}}, free=["n_D"])["exponent"]
    assert not energy_terms({"n_D": {"loc": 0.5, "scale": 1.0}}, free=["B0"])["exponent"]


def test_rho_lp_star_relation():
    p = models.default_params()
    assert abs((11 * float(p.rho_cp) + 9 * float(p.rho_lp_star)) / 20 - float(p.rho_lp)) < 1e-9
