"""NUTS (NumPyro's kernel) over a potential whose data are arguments of one compiled program.

`numpyro.infer.MCMC` closes over its potential: the MAP point, the whitening factor and the
observations become constants of its programs, so a job compiles its sampler again for
every seed, every change of data and even between warmup and draws (two programs). Here
the kernel's potential is built from arguments (`hmc(potential_fn_gen=...)`), and warmup
and draws run the same program, a fixed number of transitions (`scan`) per call with the
warmup's adaptation switched by the state's counter. A problem of one shape (model, free
parameters, test kinds, grid sizes) therefore compiles one program, which the persistent
compilation cache serves to every later run, seed and data set of that shape.

Chains run one per device (`pmap`) where XLA sees enough devices (the CLI exposes one per
core) and the caller allows it, else vectorised on one. Not allowed where a scene uses a
diffrax solver: under `pmap`, equinox's checkpointed while loop (diffrax's adjoint) fails
to differentiate a vector field that closes over the sampler's arguments ("Closure-
converted function called with different dynamic arguments"; bundled job with Tsit5,
equinox as pinned); vectorised it works.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import NamedTuple

import jax
import numpy as np


class Draws(NamedTuple):
    """One call's transitions, axes (chain, transition)."""

    z: np.ndarray  # positions (whitened coordinates)
    diverging: np.ndarray
    energy: np.ndarray
    num_steps: np.ndarray


class Sampler:
    """NUTS with a dense mass matrix, adapted during the first `warmup` transitions.

    `potential_gen(*args)` returns the potential of a position; `args` are the arrays
    (data, whitening) passed to every call. `init` returns the state of each chain (leading
    axis: chain); `run(state, args, steps)` advances every chain by `steps` transitions."""

    def __init__(self, potential_gen: Callable, warmup: int, chains: int,
                 target_accept: float, max_tree_depth: int, parallel: bool = True):
        from numpyro.infer.hmc import hmc

        self.warmup, self.chains = warmup, chains
        self._init_kernel, self._sample_kernel = hmc(potential_fn_gen=potential_gen,
                                                     algo="NUTS")
        self._settings = dict(num_warmup=warmup, dense_mass=True,
                              target_accept_prob=target_accept,
                              max_tree_depth=max_tree_depth, trajectory_length=None)
        self.parallel = parallel and 1 < chains <= jax.local_device_count()
        self._init = self._over_chains(self._init_one, (0, 0, None))
        self._runs: dict[int, Callable] = {}

    def _over_chains(self, fn: Callable, in_axes: tuple) -> Callable:
        if self.parallel:
            return jax.pmap(fn, in_axes=in_axes)
        return jax.jit(jax.vmap(fn, in_axes=in_axes))

    def _init_one(self, start, key, args):
        from numpyro.infer.util import ParamInfo

        return self._init_kernel(ParamInfo(*start), model_args=args, rng_key=key,
                                 **self._settings)

    def init(self, w0: np.ndarray, potential: np.ndarray, grad: np.ndarray, key: jax.Array,
             args: tuple):
        """States at the positions `w0` (chain, dim), where the potential and its gradient
        are already known (the initialisation then does not evaluate, nor compile, the
        potential), one key per chain from `key`."""
        keys = jax.random.split(key, self.chains)
        start = tuple(jax.numpy.asarray(a, float) for a in (w0, potential, grad))
        return self._init(start, keys, args)

    def prepare(self, w0: np.ndarray, key: jax.Array, args: tuple):
        """Set the kernel up without running it (a state resumed from a checkpoint): the
        kernel's transition is defined by tracing its initialisation. Returns the shapes of
        the chains' state."""
        w0 = jax.numpy.asarray(w0, float)
        return jax.eval_shape(self._init, (w0, w0[:, 0], w0),
                              jax.random.split(key, self.chains), args)

    def _program(self, steps: int) -> Callable:
        def chain(s, a):
            def one(s, _):
                s = self._sample_kernel(s, model_args=a)
                return s, (s.z, s.diverging, s.energy, s.num_steps)

            return jax.lax.scan(one, s, None, length=steps)

        return self._over_chains(chain, (0, None))

    def run(self, state, args: tuple, steps: int):
        """`steps` transitions of every chain: the new state and the draws."""
        if steps not in self._runs:
            self._runs[steps] = self._program(steps)
        state, out = self._runs[steps](state, args)
        return state, Draws(*(np.asarray(x) for x in jax.device_get(out)))


@lru_cache(maxsize=8)
def sampler_for(potential_gen: Callable, warmup: int, chains: int, target_accept: float,
                max_tree_depth: int, parallel: bool = True) -> Sampler:
    """One `Sampler` per setting in a process, so that jobs of one shape run in one process
    (tests, batch workers) reuse its compiled programs, not only the persistent cache."""
    return Sampler(potential_gen, warmup, chains, target_accept, max_tree_depth, parallel)
