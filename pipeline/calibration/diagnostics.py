"""The verdict of a calibration run: the thresholds its diagnostics must meet.

One place for them, read by the sampler's outputs (`report`), the CLI, batches and studies.
"""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.io import atomic_write

RHAT_MAX = 1.01
ESS_MIN = 400
# chains whose adapted step sizes differ by more than this factor did not agree on the
# posterior's scale in their warmup: on the synthetic new sand, 0.111 against 0.049 (2.3x)
# came with 37 divergences at 500 warmup iterations and target_accept 0.95, 0.041 against
# 0.036 with none at 1000 and 0.99 (reports/new_sand/README.md)
STEP_SPREAD_MAX = 2.0


def verdict(rhat_max: float, ess_bulk_min: float, divergences: int, n_failed: int,
            by_quantity: tuple[dict[str, float], dict[str, float]] | None = None) -> dict:
    """Pass when max r-hat <= 1.01, min bulk ESS >= 400 and no divergences. With
    `by_quantity` (bulk ESS and r-hat per sampled quantity), a verdict failed on r-hat or
    ESS names the quantities slowest to mix (`slowest`)."""
    failed = []
    mixing = not (rhat_max <= RHAT_MAX and ess_bulk_min >= ESS_MIN)
    if not rhat_max <= RHAT_MAX:
        failed.append(f"max r_hat {rhat_max:.3f} > {RHAT_MAX}")
    if not ess_bulk_min >= ESS_MIN:
        failed.append(f"min ess_bulk {ess_bulk_min:.0f} < {ESS_MIN}")
    if divergences > 0:
        failed.append(f"{divergences} divergent transitions")
    out = {"verdict": "pass" if not failed else "fail", "failed": failed,
           "rhat_max": rhat_max, "ess_bulk_min": ess_bulk_min, "divergences": divergences,
           "failed_solves_in_draws": n_failed,
           "thresholds": {"rhat_max": RHAT_MAX, "ess_bulk_min": ESS_MIN, "divergences": 0}}
    if mixing and by_quantity is not None:
        out["slowest"] = slowest(*by_quantity)
    return out


def slowest(ess_bulk: dict[str, float], r_hat: dict[str, float], k: int = 3) -> list[dict]:
    """The `k` sampled quantities with the fewest effective draws, for a failed verdict:
    where a user looks first (more draws, a tighter prior, or the parameter fixed)."""
    order = sorted(ess_bulk, key=lambda n: (ess_bulk[n] if ess_bulk[n] == ess_bulk[n]
                                            else -1.0))
    return [{"parameter": n, "ess_bulk": float(ess_bulk[n]), "r_hat": float(r_hat[n])}
            for n in order[:k]]


def step_size_warning(step_sizes: list[float]) -> str | None:
    """One line when the chains' adapted step sizes are more than `STEP_SPREAD_MAX` apart
    (the warmup was too short for them to agree), else None."""
    steps = [float(s) for s in step_sizes]
    if len(steps) < 2 or min(steps) <= 0 or max(steps) / min(steps) <= STEP_SPREAD_MAX:
        return None
    return (f"the chains' step sizes are {max(steps) / min(steps):.1f}x apart "
            f"({', '.join(f'{s:.3g}' for s in steps)}): their warmup did not agree on the "
            "posterior's scale; a longer [sampler] warmup")


def limit_state_warning(shares: dict[str, dict[str, float]]) -> str | None:
    """One line naming the test that most often starts outside hypoplasticity's limit
    states in the draws (`report.outside_limit_states`), else None."""
    worst = [(s, name, side) for name, by in shares.items() for side, s in by.items() if s > 0]
    if not worst:
        return None
    s, name, side = max(worst)
    state = "looser than Bauer's loosest e_i(p0)" if side == "looser_than_e_i" else \
        "denser than Bauer's densest e_d(p0)"
    more = f" (and {len(worst) - 1} more test-side pairs)" if len(worst) > 1 else ""
    return (f"in {s:.0%} of the draws test {name} starts {state}{more}: a state the model "
            "excludes, which the likelihood does not reject (a limit void ratio fixed "
            "outside its sampled bound; docs/physics.md)")


def slowest_text(rows: list[dict]) -> str:
    """`slowest`'s rows in one phrase: 'lambda1 (ESS 26, r-hat 1.083), B0 (ESS 31, ...)'."""
    return ", ".join(f"{r['parameter']} (ESS {r['ess_bulk']:.0f}, r-hat {r['r_hat']:.3f})"
                     for r in rows)


def write_json(path: Path, obj) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2, default=float)))
