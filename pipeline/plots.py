"""Figures people would rather look at than read: q and eps_v against eps_a."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .io import atomic_write


def plot_curves(curves: dict[str, pd.DataFrame], path: str | Path) -> None:
    """Two panels, `q(eps_a)` and `eps_v(eps_a)`, one line per curve; PNG written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for label, df in curves.items():
        a1.plot(100 * df.eps_a, df.q_kpa, label=label)
        a2.plot(100 * df.eps_a, 100 * df.eps_v, label=label)
    a1.set(xlabel="axial strain eps_a [%]", ylabel="q [kPa]")
    a2.set(xlabel="axial strain eps_a [%]", ylabel="volumetric strain eps_v [%] (contraction +)")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    a1.legend(fontsize=8)
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
