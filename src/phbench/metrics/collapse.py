"""A collapsed posterior: a latent that carries almost nothing the prior does not (metrics §16).

The logged `train/loss/dyn` is the KL(post || prior) clipped at the free bits `kl_free`, so a
value at `kl_free` cannot tell a posterior at the floor from one below it; `train/wm/kl_raw` is
the same KL before the clip. A run's posterior is called collapsed when the raw KL is below
`kl_free` in more than `COLLAPSED_FRACTION` of its logged updates: the image then moves the
latent by less than the free bits allow for nothing.
"""

from __future__ import annotations

import pandas as pd

RAW_KL = "train/wm/kl_raw"
COLLAPSED_FRACTION = 0.5


def below_free_bits(train: pd.DataFrame, kl_free: float) -> float | None:
    """Fraction of logged updates whose raw KL is below `kl_free`; None without the column."""
    if RAW_KL not in train.columns:
        return None
    values = train[RAW_KL].dropna()
    if values.empty:
        return None
    return float((values < kl_free).mean())


def collapse_line(train: pd.DataFrame, kl_free: float) -> str | None:
    """One line naming a collapsed posterior, None for a run that is not (or cannot tell)."""
    fraction = below_free_bits(train, kl_free)
    if fraction is None or fraction <= COLLAPSED_FRACTION:
        return None
    return (
        f"posterior collapsed: raw KL below kl_free={kl_free:g} in {100 * fraction:.0f}% of "
        "logged updates (docs/metrics.md §16)"
    )
