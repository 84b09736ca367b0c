"""Which terms of the uniform GSH equations a scene keeps (docs/physics.md).

A `Terms` is static configuration (hashable, not traced): changing it recompiles, while
parameters stay traced. The full model is `Terms(Tg="dynamic", cap=..., P_T=True,
viscous=True)`; each reduction below removes one group of terms:

| field      | reduction when False / "stationary" | valid when |
|------------|--------------------------------------|------------|
| `Tg`       | stationary `T_g` from n9              | loading slow against the `T_g` relaxation |
| `cap`      | `C = 1`                                | far from the caps / virgin consolidation |
| `P_T`      | `a = 0`: no `P_T`, no `b'(rho)` term   | `T_g^2` terms negligible (quasi-static) |
| `viscous`  | no `eta_g`, `zeta_g` stress            | `eta1 T_g v_s << P` |
| `exponent` | `n_D = 1/2`: the seed's `sqrt(Delta)`       | `n_D` fixed at 1/2 |

`exponent` is the one field that is no approximation: without it the energy is the
seed's exactly and skips the exp and log of `n_D`; a scene simulated with `n_D != 1/2`
and `exponent=False` ends at its first point with `Status.EXPONENT`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .families import HYPOPLASTIC, MODELS


@dataclass(frozen=True)
class Terms:
    """Static choice of kept terms and of the model variant."""

    Tg: str = "stationary"
    cap: bool = False
    P_T: bool = True
    viscous: bool = True
    exponent: bool = False  # the energy's `n_D` read (den2 generalised; models/energy.py)
    model: str = "seed"

    def __post_init__(self) -> None:
        if self.Tg not in ("dynamic", "stationary"):
            raise ValueError(f"Tg must be 'dynamic' or 'stationary', got {self.Tg!r}")
        if self.model not in MODELS:
            raise ValueError(f"unknown model '{self.model}' (choose from {', '.join(MODELS)})")

    @property
    def dynamic(self) -> bool:
        return self.Tg == "dynamic"

    def full(self) -> Terms:
        """Every term kept (the reference of the reduction benchmarks); the cap stays as given."""
        return replace(self, Tg="dynamic", P_T=True, viscous=True)

    @property
    def hypoplastic(self) -> bool:
        return self.model == HYPOPLASTIC

    def label(self) -> str:
        """Short text naming the kept terms, e.g. `Tg=stationary,C=1,P_T,viscous`."""
        if self.hypoplastic:
            return "rate law, no GSH terms"
        parts = [f"Tg={self.Tg}", "C" if self.cap else "C=1"]
        parts.append("P_T" if self.P_T else "a=0")
        parts.append("viscous" if self.viscous else "no-viscous")
        if self.exponent:
            parts.append("n_D")
        return ",".join(parts)
