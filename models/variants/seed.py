"""`seed`: the GSH of the seed paper, no additions (n2a, n3, n12 as written there)."""

from .base import Variant

VARIANT = Variant(
    "seed", "the seed paper's GSH",
    fixed={"alpha": 0.78, "alpha1": 0.0},
)
