"""The paired stage-2 experiment's analysis, pre-registered in docs/metrics.md §14.

Input: the paired evaluations (`phbench.paired_eval`), one frame of episodes per evaluated run,
labelled by parent seed, arm and fork seed (`PARENT_ARM` for a parent's own pair). Per parent p
and arm A against a reference R, over the paired episodes e:

    return:  d_p = mean_e (G_{A,e} - G_{R,e})
    TEC:     d_p = mean_e (log TEC_{A,e} - log TEC_{R,e})        TEC = work + heat (Eq. 9)
    MSJ:     d_p = mean_e (log MSJ_{A,e} - log MSJ_{R,e})

where an arm with several fork seeds enters as the mean of its seeds' values per episode (the
mean of the logs for TEC and MSJ). Across parents: the mean of d_p and its Student-t 95%
interval (n - 1 df). Beside each contrast the A/A null, the reference arm's fork seed 1 minus
seed 0 on the same scale, and the contrast in units of the A/A's root mean square. A primary
contrast is detected when all the planned parents are in, its interval excludes 0 and every
parent's d_p has the same sign; before that it is pending, whatever its parents so far show.
"At equal return" holds when a return interval lies within +/-10% of the reference's mean return.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from phbench.metrics.stats import t_interval

PARENT_ARM = "parent"  # a parent's own kept pair, evaluated beside its forks
MEASURES = ("return", "tec", "msj")
LOG_MEASURES = ("tec", "msj")
EQUAL_RETURN_FRACTION = 0.10


@dataclass(frozen=True)
class Contrast:
    arm: str
    against: str
    measures: tuple[str, ...]
    primary: bool = False


def episode_measures(rows: pd.DataFrame) -> pd.DataFrame:
    """Per episode: return, log TEC (work + heat), log MSJ, mean |a|, upright fraction."""
    tec = rows["tec_work"] + rows["tec_heat"]
    return pd.DataFrame(
        {
            "parent_seed": rows["parent_seed"],
            "arm": rows["arm"],
            "fork_seed": rows["fork_seed"],
            "episode": rows["episode"],
            "start_state": rows["start_state"],
            "pair": rows["pair"],
            "return": rows["return"],
            "tec": np.log(tec),
            "msj": np.log(rows["msj"]),
            "tec_raw": tec,
            "msj_raw": rows["msj"],
            "mean_abs_action": rows["mean_abs_action"],
            "upright_fraction": rows["upright_fraction"],
        }
    )


def check_pairing(episodes: pd.DataFrame) -> None:
    """Every run of one parent must descend from one kept pair and have the same episodes from
    the same start states."""
    for parent, group in episodes.groupby("parent_seed"):
        pairs = sorted(group["pair"].astype(str).unique())
        if len(pairs) > 1:
            raise ValueError(
                f"parent seed {parent}: runs descend from different parent states "
                f"(kept pairs {', '.join(pairs)}); a parent trained again needs its forks and "
                "evaluations redone"
            )
        starts = group.groupby(["arm", "fork_seed"])["start_state"].apply(tuple)
        if starts.nunique() > 1:
            raise ValueError(
                f"parent seed {parent}: runs were evaluated from different start states"
            )


def arm_episodes(
    episodes: pd.DataFrame, parent: int, arm: str, fork_seed: int | None = None
) -> pd.DataFrame:
    """(episodes, measures) of one arm at one parent, fork seeds averaged (or one seed's)."""
    group = episodes[(episodes["parent_seed"] == parent) & (episodes["arm"] == arm)]
    if fork_seed is not None:
        group = group[group["fork_seed"] == fork_seed]
    if group.empty:
        raise KeyError(f"no paired evaluation of arm '{arm}' at parent seed {parent}")
    return group.groupby("episode")[list(MEASURES)].mean().sort_index()


def per_parent(
    episodes: pd.DataFrame,
    arm: str,
    against: str,
    measure: str,
    arm_seed: int | None = None,
    against_seed: int | None = None,
) -> dict[int, float]:
    """d_p for every parent that has both arms: the episode-mean difference of `measure`."""
    out = {}
    for parent in sorted(episodes["parent_seed"].unique()):
        try:
            a = arm_episodes(episodes, parent, arm, arm_seed)[measure]
            b = arm_episodes(episodes, parent, against, against_seed)[measure]
        except KeyError:
            continue
        if not a.index.equals(b.index):
            raise ValueError(
                f"parent seed {parent}: arms '{arm}' and '{against}' have different episodes"
            )
        out[int(parent)] = float((a - b).mean())
    return out


def aa_null(episodes: pd.DataFrame, reference: str, measure: str) -> dict[int, float]:
    """The reference arm's fork seed 1 minus fork seed 0, per parent."""
    return per_parent(episodes, reference, reference, measure, arm_seed=1, against_seed=0)


def contrast_rows(
    episodes: pd.DataFrame,
    contrasts: Sequence[Contrast],
    reference: str,
    parents_planned: int | None = None,
) -> pd.DataFrame:
    """One row per (contrast, measure): per-parent d_p, mean, t interval, parents agreeing in
    sign, the A/A null's mean and interval, the contrast in A/A units, whether all
    `parents_planned` parents are in (`complete`; always, when None), and for primary contrasts
    whether it was detected; for return, whether it lies within +/-10% of the reference's
    mean return."""
    reference_return = float(
        episodes[episodes["arm"] == reference].groupby("parent_seed")["return"].mean().mean()
    )
    rows = []
    for contrast in contrasts:
        for measure in contrast.measures:
            d = per_parent(episodes, contrast.arm, contrast.against, measure)
            aa = aa_null(episodes, reference, measure)
            values = np.array(list(d.values()))
            low, high = t_interval(values)
            aa_values = np.array(list(aa.values()))
            aa_low, aa_high = t_interval(aa_values)
            aa_rms = float(np.sqrt(np.mean(aa_values**2))) if len(aa_values) else float("nan")
            mean = float(values.mean()) if len(values) else float("nan")
            signs = {np.sign(v) for v in values}
            row = {
                "arm": contrast.arm,
                "against": contrast.against,
                "measure": measure,
                "primary": contrast.primary,
                "parents": len(values),
                **{f"parent{p}": v for p, v in d.items()},
                "mean": mean,
                "low": low,
                "high": high,
                "same_sign": len(values) > 0 and len(signs) == 1 and 0 not in signs,
                "aa_mean": float(aa_values.mean()) if len(aa_values) else float("nan"),
                "aa_low": aa_low,
                "aa_high": aa_high,
                "in_aa_units": mean / aa_rms if aa_rms > 0 else float("nan"),
            }
            excludes_zero = bool(np.isfinite(low) and (low > 0 or high < 0))
            row["complete"] = parents_planned is None or len(values) >= parents_planned
            row["detected"] = bool(
                contrast.primary and row["complete"] and excludes_zero and row["same_sign"]
            )
            if measure == "return":
                bound = EQUAL_RETURN_FRACTION * abs(reference_return)
                row["equal_return"] = bool(np.isfinite(low) and -bound <= low and high <= bound)
            rows.append(row)
    return pd.DataFrame(rows)


def contrasts_of(plan: Mapping) -> list[Contrast]:
    """The primary contrasts of the experiment's plan, then (exploratory) every arm against the
    reference and strong's control, on the measures no primary contrast of the pair holds (so
    `strong` vs `frozen` is primary on TEC, exploratory on return and MSJ)."""
    reference = plan["reference"]
    primary = [
        Contrast(c["arm"], c["against"], tuple(c["measures"]), primary=True)
        for c in plan["primary"]
    ]
    taken: dict[tuple[str, str], set[str]] = {}
    for c in primary:
        taken.setdefault((c.arm, c.against), set()).update(c.measures)
    pairs = [(arm, reference) for arm in plan["arms"] if arm != reference]
    if "action_l2" in plan["arms"] and "strong" in plan["arms"]:
        pairs.append(("action_l2", "strong"))
    exploratory = []
    for arm, against in pairs:
        left = tuple(m for m in MEASURES if m not in taken.get((arm, against), set()))
        if left:
            exploratory.append(Contrast(arm, against, left))
    return [*primary, *exploratory]


def arm_means(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per parent and arm (fork seeds pooled): mean return, TEC, MSJ, |a| and upright fraction
    over the paired episodes, with the number of runs: what the figures draw."""
    return (
        episodes.groupby(["parent_seed", "arm"])
        .agg(
            runs=("fork_seed", "nunique"),
            episodes=("episode", "count"),
            ret=("return", "mean"),
            tec=("tec_raw", "mean"),
            msj=("msj_raw", "mean"),
            mean_abs_action=("mean_abs_action", "mean"),
            upright_fraction=("upright_fraction", "mean"),
        )
        .rename(columns={"ret": "return"})
        .reset_index()
    )


def load_evaluations(folder: Path | str) -> pd.DataFrame:
    """Every paired-evaluation CSV below `folder` (`paired_eval/seed<p>/<arm>-fork_seed<k>.csv`
    and `parent.csv`), concatenated with their labels."""
    frames = []
    for path in sorted(Path(folder).glob("seed*/*.csv")):
        frame = pd.read_csv(path)
        parent = int(path.parent.name.removeprefix("seed"))
        if path.stem == PARENT_ARM:
            arm, fork_seed = PARENT_ARM, -1
        else:
            arm, _, seed = path.stem.rpartition("-fork_seed")
            fork_seed = int(seed)
        frames.append(frame.assign(parent_seed=parent, arm=arm, fork_seed=fork_seed))
    if not frames:
        raise FileNotFoundError(f"no paired evaluations below {folder}")
    return pd.concat(frames, ignore_index=True)


def evaluation_path(folder: Path | str, parent_seed: int, arm: str, fork_seed: int | None) -> Path:
    """Where a run's paired evaluation is filed below the experiment's `paired_eval/` folder."""
    name = PARENT_ARM if arm == PARENT_ARM else f"{arm}-fork_seed{int(fork_seed)}"
    return Path(folder) / f"seed{int(parent_seed)}" / f"{name}.csv"
