"""Where NUTS diverges, by test: divergent draws replayed as leapfrog trajectories.

NumPyro keeps the draw of a divergent transition, not the point where its trajectory
diverged. From a few divergent draws, trajectories with fresh momenta (the chain's
adapted step size and mass matrix, a random direction in time) are integrated until the
Hamiltonian error passes NumPyro's limit (`MAX_DELTA_ENERGY`) or the potential is
infinite: that point is where the sampler's integrator breaks down. The potential is a
sum over the fitted tests plus the prior, so the jump there splits by test:

- a test whose curve the likelihood cannot use there (a failed solve; a yield where the
  job rejects yields) is a wall, named with its status and the strain where it stopped;
- otherwise the test whose log-likelihood falls most from the draw to that point is the
  stiff one (a curvature the step size cannot follow), unless the prior and the noise
  scales account for more of the rise (a funnel), which is then said.

Replays cost gradients of the potential; `budget` caps how many a run spends (after the
draws, only where some transition diverged), `REPLAYS` how many it tries per draw. A
divergence that no replay reproduces within twice its transition's length is said to be
so: it was a rare momentum, not a region.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import numpy as np

MAX_DELTA_ENERGY = 1000.0  # numpyro.infer.hmc_util's default, which the sampler keeps
DRAWS = 8  # divergent draws replayed, at most
REPLAYS = 4  # replays of each, at most (each divergence point found costs a fit of every test)
MAX_STEPS = 256  # leapfrog steps of one replay, at most


def replay(potential: Callable, w0: np.ndarray, step: float, inv_mass: np.ndarray,
           rng: np.random.Generator, max_steps: int
           ) -> tuple[np.ndarray | None, int, float]:
    """One leapfrog trajectory from `w0` with a momentum drawn from `N(0, inv_mass^-1)`:
    `(w, steps, delta_H)` at the first point where the energy error passes
    `MAX_DELTA_ENERGY` or the potential is not finite (`delta_H = inf`), or `(None,
    max_steps, delta_H)` where it stays below within `max_steps`. `potential(w)` returns
    the potential and its gradient."""
    m_sqrt = np.linalg.cholesky(np.linalg.inv(inv_mass))
    p = m_sqrt @ rng.standard_normal(len(w0))
    eps = step * rng.choice((-1.0, 1.0))
    u, g = potential(w0)
    h0 = u + 0.5 * p @ inv_mass @ p
    w, dh = np.array(w0, float), 0.0
    for k in range(1, max_steps + 1):
        p = p - 0.5 * eps * g
        w = w + eps * (inv_mass @ p)
        u, g = potential(w)
        if not (np.isfinite(u) and np.all(np.isfinite(g))):
            return w, k, np.inf
        p = p - 0.5 * eps * g
        dh = u + 0.5 * p @ inv_mass @ p - h0
        if not dh <= MAX_DELTA_ENERGY:
            return w, k, float(dh)
    return None, max_steps, float(dh)


def locate(potential: Callable, fit: Callable, names: list[str], w: np.ndarray,
           diverging: np.ndarray, num_steps: np.ndarray, step: np.ndarray,
           inv_mass: np.ndarray, budget: int, seed: int = 0,
           coordinates: tuple[list[str], Callable] | None = None) -> dict | None:
    """Replay divergent draws and name what happens where they diverge.

    `w` (chain, draw, dim) are the draws in the sampler's coordinates, `diverging` and
    `num_steps` (chain, draw) its transitions' flags and lengths, `step` (chain,) and
    `inv_mass` (chain, dim, dim) its adapted settings; `potential(w)` returns the
    potential and its gradient. `fit(W)` (rows of positions) returns `fit_by_test`'s
    arrays for the tests `names` (`loglik`, `ok`, `Status` values, `fail_eps_a`). At most
    `budget` gradients are spent. `coordinates`, the names of the model's coordinates and
    the map of rows of positions to them, adds the direction in which the replays ran
    from the draws to where they diverged (the principal one, `direction`). Returns None
    where nothing diverged or `budget` is 0, else the replays' counts, one record per
    reproduced divergence and a `line` that says it in words."""
    where = np.argwhere(np.asarray(diverging, bool))
    if len(where) == 0 or budget <= 0:
        return None
    rng = np.random.default_rng(seed)
    picks = where[rng.choice(len(where), min(DRAWS, len(where)), replace=False)]
    starts, ends, spent, tried = [], [], 0, 0
    while spent + 1 < budget and tried < REPLAYS * len(picks):  # round robin over draws
        c, d = picks[tried % len(picks)]
        steps = int(min(MAX_STEPS, 2 * num_steps[c, d] + 8, budget - spent - 1))
        end, used, _ = replay(potential, w[c, d], float(step[c]), inv_mass[c], rng, steps)
        spent, tried = spent + used + 1, tried + 1  # and one at the start
        if end is not None:
            starts.append(w[c, d])
            ends.append(end)
    out = {"divergent_draws": len(where), "draws_replayed": len(picks), "replays": tried,
           "gradients": spent, "diverged": len(ends), "at": []}
    if ends:
        at_start, at_end = fit(np.array(starts)), fit(np.array(ends))
        if coordinates is not None:
            out["direction"] = _principal(coordinates[0], coordinates[1](np.array(ends))
                                          - coordinates[1](np.array(starts)))
        pot_start = np.array([potential(x)[0] for x in starts])
        pot_end = np.array([potential(x)[0] for x in ends])
        for j in range(len(ends)):
            out["at"].append(_blame(names, {k: v[j] for k, v in at_start.items()},
                                    {k: v[j] for k, v in at_end.items()},
                                    pot_end[j] - pot_start[j]))
    out["line"] = _line(out)
    return out


def _principal(keys: list[str], moves: np.ndarray, k: int = 3) -> str:
    """The principal direction of the displacements `moves` (rows; their signs do not
    matter) by its `k` largest components: '+0.95 z_h_c -0.30 z_B0'."""
    from pipeline.calibration.infer import direction_text

    unit = moves / np.maximum(np.linalg.norm(moves, axis=1, keepdims=True), 1e-300)
    v = np.linalg.svd(unit, full_matrices=False)[2][0]
    return direction_text(keys, v * np.sign(v[np.argmax(np.abs(v))]), k)


def _blame(names: list[str], start: dict, end: dict, rise: float) -> dict:
    """What one divergence point is: a test that fails there, else the test whose
    log-likelihood falls most (or the prior, where it rises more), with the fall."""
    from models.status import Status

    failed = [i for i in range(len(names)) if not end["ok"][i]]
    if failed:
        i = failed[0]
        return {"test": names[i], "how": "fails",
                "status": Status(int(end["status"][i])).name.lower(),
                "eps_a": float(abs(end["fail_eps_a"][i])), "tests_failing": len(failed)}
    if not np.isfinite(rise):  # every curve usable: a constraint of the parameters
        return {"test": None, "how": "wall"}
    fall = np.asarray(start["loglik"]) - np.asarray(end["loglik"])
    i = int(np.argmax(fall))
    prior = float(rise - fall.sum())
    if prior > fall[i]:
        return {"test": None, "how": "prior", "fall": prior}
    out = {"test": names[i], "how": "falls", "fall": float(fall[i])}
    if int(end["status"][i]) != Status.OK:  # a usable curve that did not solve: held
        out.update(held=Status(int(end["status"][i])).name.lower(),
                   eps_a=float(abs(end["fail_eps_a"][i])))
    return out


def _line(out: dict) -> str:
    head = (f"{out['diverged']} of {out['replays']} leapfrog replays from "
            f"{out['draws_replayed']} of the {out['divergent_draws']} divergent draws "
            "diverged")
    if not out["at"]:
        return (head + " (twice their transitions' length): the divergences are rare "
                "momenta, not one region of the posterior")
    what: dict[tuple, list[dict]] = {}
    for r in out["at"]:
        what.setdefault((r["how"], r["test"], r.get("status")), []).append(r)
    parts = []
    for (how, test, status), rows in sorted(what.items(), key=lambda kv: -len(kv[1]))[:3]:
        n = len(rows)
        if how == "fails":
            eps = np.median([r["eps_a"] for r in rows])
            parts.append(f"{n} where test {test} fails ({status} at eps_a {eps:.3g})")
        elif how == "falls":
            fall = np.median([r["fall"] for r in rows])
            held = [r for r in rows if "held" in r]
            note = ""
            if held:  # the hold's kink, where a curve starts to be held, can be the cause
                status = Counter(r["held"] for r in held).most_common(1)[0][0]
                eps = np.median([r["eps_a"] for r in held])
                note = (f"; its curve held as plastic from {status} at eps_a {eps:.3g} in "
                        f"{len(held)} of them")
            parts.append(f"{n} where the log-likelihood of test {test} falls most (by "
                         f"{fall:.3g}{note})")
        elif how == "prior":
            parts.append(f"{n} where the prior and noise scales rise most (a funnel)")
        else:
            parts.append(f"{n} where the potential is infinite with every test's curve "
                         "usable (a constraint of the parameters)")
    rest = len(what) - 3
    return (head + ": " + "; ".join(parts) + (f"; {rest} other kinds" if rest > 0 else "")
            + (f"; they ran along ({out['direction']})" if "direction" in out else ""))
