"""Stiff and extreme cases (small versions of `gsh bench stability`): nothing non-finite
leaves the integrator unflagged, and where the physics fixes the outcome, the status is
the expected one."""

import pytest

from pipeline.studies.stability import cases, float32_row, run_case

CASES = {c.name: c for c in cases()}
# the stiffness ratio (fastest over slowest rate) each stiff case must reach, so that the
# set spans the range it claims
STIFFNESS = {"stiff_Tg_b0_1e-01": 1e3, "stiff_Tg_b0_1e-05": 1e7}


@pytest.mark.parametrize("name", list(CASES))
def test_no_unflagged_nonfinite(name):
    row = run_case(CASES[name], small=True, repeats=1)
    assert row["outputs_finite_at_valid"], row
    if name in STIFFNESS:
        assert row["stiffness_ratio"] >= STIFFNESS[name], row
    if row["status"] == "ok":
        assert row["gradient_finite"], row
        assert row["valid_points"] == row["points"]
    else:  # a flagged curve says where it ends
        assert row["valid_points"] < row["points"], row
    assert row["as_expected"], row


def test_float32_is_finite_or_flagged_and_close_to_float64():
    row = float32_row(small=True)
    assert row["status"] != "failed", row  # the process ran
    assert row["dtype"] == "float32" and row["outputs_finite_at_valid"], row
    if row["status"] == "ok":  # single precision: ~1e-7 per operation, far above 1e-8 here
        assert 1e-8 < row["err_q_rel_vs_float64"] < 1e-3, row
