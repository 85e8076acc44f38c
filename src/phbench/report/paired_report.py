"""The paired stage-2 experiment's tables and figures, from its compact records alone.

Reads ``<scores>/paired_eval/`` and ``<scores>/action_gradient/`` and writes, into
``<tables root>/<experiment>/<budget>/``:

    paired_contrasts.csv|md|tex  every contrast (`paired.contrast_rows`): per-parent values, mean,
                                 t interval, A/A null, detection for the primary ones
    paired_arms.csv              per parent and arm: mean return, TEC, MSJ, |a|, upright fraction
    action_gradient.csv|md       per parent and predictor (`metrics.action_gradient.summarize`)

and into ``<figures root>/<experiment>/<budget>/`` paired_tec_return and paired_tec_action (png,
pdf): each arm's mean per parent, joined to the same parent's reference arm.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from phbench.metrics import action_gradient
from phbench.metrics.stats import t_interval
from phbench.report import paired
from phbench.report.figures.save import save_figure
from phbench.rundir import records

MEASURE_LABELS = {"return": "return difference", "tec": "log TEC ratio", "msj": "log MSJ ratio"}


def _number(value: float, decimals: int = 3) -> str:
    return "" if value is None or not np.isfinite(value) else f"{value:.{decimals}f}"


def _interval_text(mean: float, low: float, high: float, decimals: int) -> str:
    """`mean [low, high]`; `mean [n/a]` where there is no interval (fewer than 2 values)."""
    mean, low, high = (_number(v, decimals) for v in (mean, low, high))
    return f"{mean} [{low}, {high}]" if low and high else f"{mean} [n/a]"


def _with_interval(row: pd.Series, prefix: str, decimals: int) -> str:
    """`_interval_text` of a contrast row's columns `<prefix>mean|low|high`."""
    return _interval_text(*(row[f"{prefix}{k}"] for k in ("mean", "low", "high")), decimals)


def rule_text(row: pd.Series, parents_planned: int) -> str:
    """The rule's verdict: detected / not detected for a primary contrast once every planned
    parent is in, pending (k of n parents) before; exploratory otherwise; and for a return
    difference whose interval lies within +/-10% of the reference's return, equal return."""
    if not row["primary"]:
        text = "exploratory"
    elif not row["complete"]:
        text = f"pending ({row['parents']} of {parents_planned} parents)"
    else:
        text = "detected" if row["detected"] else "not detected"
    if row["measure"] == "return" and row.get("equal_return") is True:
        text += "; equal return"
    return text


CONTRASTS_CAPTION = (
    "Per parent: the arm minus the arm it is against over the paired episodes (an arm with two "
    "fork seeds enters as their mean per episode); return as a difference, TEC and MSJ as the "
    "mean log-ratio (docs/metrics.md §14). mean [95% t CI]: over parents, Student t with "
    "parents - 1 df (n/a with one parent). A/A null: frozen fork seed 1 minus seed 0 on the same "
    "scale; in A/A units: the mean over the A/A's root mean square over parents. rule: a primary "
    "contrast is detected when its interval excludes 0 and every parent has its sign, pending "
    "until every planned parent is in; equal return: the return difference's interval lies "
    "within +/-10% of the reference's return; every other contrast is exploratory. budget=cpu, "
    "walker_stand; not the paper's protocol."
)


def contrasts_markdown(table: pd.DataFrame, parents: list[int], parents_planned: int) -> str:
    head = [
        "contrast",
        "measure",
        *[f"parent {p}" for p in parents],
        "mean [95% t CI]",
        "A/A null [95% t CI]",
        "in A/A units",
        "rule",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, row in table.iterrows():
        decimals = 1 if row["measure"] == "return" else 3
        rule = rule_text(row, parents_planned)
        cells = [
            f"{row['arm']} vs {row['against']}",
            MEASURE_LABELS[row["measure"]],
            *[_number(row.get(f"parent{p}", np.nan), decimals) for p in parents],
            _with_interval(row, "", decimals),
            _with_interval(row, "aa_", decimals),
            _number(row["in_aa_units"], 2),
            rule,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n" + CONTRASTS_CAPTION + "\n"


def contrasts_latex(table: pd.DataFrame, parents_planned: int) -> str:
    lines = [
        r"\begin{tabular}{llrrrl}",
        r"\toprule",
        r"contrast & measure & mean & 95\% t CI & A/A null & rule \\",
        r"\midrule",
    ]
    for _, row in table.iterrows():
        d = 1 if row["measure"] == "return" else 3
        rule = rule_text(row, parents_planned)
        name = f"{row['arm']} vs {row['against']}".replace("_", r"\_")
        lines.append(
            f"{name} & {MEASURE_LABELS[row['measure']]} & {_number(row['mean'], d)} & "
            f"[{_number(row['low'], d)}, {_number(row['high'], d)}] & "
            f"{_number(row['aa_mean'], d)} & {rule} \\\\"
        )
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


ALL_PARENTS = "all"  # the parent cell of a row that summarizes every parent's check


def gradient_table(folder: Path) -> pd.DataFrame:
    """Per parent and predictor `action_gradient.summarize`; with two or more parents, a row per
    predictor (parent `ALL_PARENTS`) of the mean over parents, its cosine interval a t interval
    over the parents' cosines."""
    frames = []
    for path in sorted(folder.glob("seed*.csv")):
        summary = action_gradient.summarize(pd.read_csv(path))
        frames.append(summary.assign(parent_seed=path.stem.removeprefix("seed")))
    if not frames:
        return pd.DataFrame()
    table = pd.concat(frames, ignore_index=True)
    if len(frames) > 1:
        pooled = []
        for predictor, group in table.groupby("predictor", sort=False):
            low, high = t_interval(group["cosine"].to_numpy())
            pooled.append(
                {
                    "predictor": predictor,
                    "states": int(group["states"].sum()),
                    "episodes": int(group["episodes"].sum()),
                    "cosine": float(group["cosine"].mean()),
                    "cosine_low": low,
                    "cosine_high": high,
                    "sign_agreement": float(group["sign_agreement"].mean()),
                    "spearman": float(group["spearman"].mean()),
                    "parent_seed": ALL_PARENTS,
                }
            )
        table = pd.concat([table, pd.DataFrame(pooled)], ignore_index=True)
    return table[["parent_seed", *[c for c in table.columns if c != "parent_seed"]]]


GRADIENT_CAPTION = (
    "Along 5 episodes of each parent's pair (policy mean), every 10th agent step: the cosine "
    "between a predictor's action gradient and MuJoCo's energy change over one agent step under "
    "a +/- 0.05 step of each action dim (docs/metrics.md §15), averaged per episode, then over "
    "episodes, with a Student-t 95% interval over the episodes; sign agreement: the fraction of "
    "(state, dim) pairs with the same sign; Spearman rho: over all (state, dim) pairs. Row "
    f"'{ALL_PARENTS}': the mean over parents, its interval a t interval over the parents' "
    "cosines. model: the energy model's grad_a Hhat; action_l2: the gradient of |a|^2; random: a "
    "normal direction. budget=cpu, walker_stand; not the paper's protocol."
)


def gradient_markdown(table: pd.DataFrame) -> str:
    head = ["parent", "predictor", "states", "cosine [95% t CI]", "sign agreement", "Spearman rho"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in table.iterrows():
        lines.append(
            f"| {r['parent_seed']} | {r['predictor']} | {r['states']} | "
            f"{_interval_text(r['cosine'], r['cosine_low'], r['cosine_high'], 3)} | "
            f"{_number(r['sign_agreement'])} | {_number(r['spearman'])} |"
        )
    return "\n".join(lines) + "\n\n" + GRADIENT_CAPTION + "\n"


def figure(means: pd.DataFrame, reference: str, x: str, path: Path, xlabel: str) -> list[Path]:
    """TEC (y) against `x`, one point per parent and arm, each joined to its parent's reference;
    written as `path`.png and .pdf (`save_figure`)."""
    import seaborn as sns
    from matplotlib.figure import Figure

    arms = sorted(means["arm"].unique(), key=lambda a: (a != reference, a))
    colours = dict(zip(arms, sns.color_palette("colorblind", len(arms)), strict=False))
    fig = Figure(figsize=(5.5, 4.0), layout="constrained")
    ax = fig.subplots()
    for _, group in means.groupby("parent_seed"):
        ref = group[group["arm"] == reference]
        for _, row in group.iterrows():
            if len(ref) and row["arm"] != reference:
                ax.plot(
                    [ref[x].iloc[0], row[x]],
                    [ref["tec"].iloc[0], row["tec"]],
                    color=colours[row["arm"]],
                    lw=0.8,
                    alpha=0.6,
                )
    for arm, group in means.groupby("arm"):
        ax.scatter(group[x], group["tec"], color=colours[arm], label=arm, s=28, zorder=3)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("TEC (work + heat), mean over paired episodes")
    ax.legend(fontsize=8, frameon=False)
    ax.set_title("stage-2 arms per parent (budget=cpu; not the paper's protocol)", fontsize=9)
    return save_figure(fig, path.parent, path.name)


TABLE_FILES = (
    "action_gradient.csv",
    "action_gradient.md",
    "paired_arms.csv",
    "paired_contrasts.csv",
    "paired_contrasts.md",
    "paired_contrasts.tex",
)
FIGURE_FILES = tuple(
    f"{name}.{ext}" for name in ("paired_tec_return", "paired_tec_action") for ext in ("png", "pdf")
)


def write(
    scores: Path, plan: Mapping, tables_root: Path, figures_root: Path, experiment
) -> list[Path]:
    """Every paired table and figure that the records allow; the paths written. A table or
    figure of these names that the records no longer give (e.g. their family was retired for a
    parent trained again, `reproduce/paired.py`) is removed, so none outlives its records."""
    budget = experiment.budget or "cpu"
    tables = Path(tables_root) / experiment.experiment_name / budget
    figures = Path(figures_root) / experiment.experiment_name / budget
    written = _write_outputs(scores, plan, tables, figures, experiment)
    for path in [tables / name for name in TABLE_FILES] + [figures / n for n in FIGURE_FILES]:
        if path not in written and path.exists():
            path.unlink()
    return written


def _write_outputs(
    scores: Path, plan: Mapping, tables: Path, figures: Path, experiment
) -> list[Path]:
    written: list[Path] = []
    gradient = gradient_table(scores / "action_gradient")
    if not gradient.empty:
        records.atomic_write_text(
            tables / "action_gradient.csv", gradient.to_csv(index=False, float_format="%.6g")
        )
        records.atomic_write_text(tables / "action_gradient.md", gradient_markdown(gradient))
        written += [tables / "action_gradient.csv", tables / "action_gradient.md"]
    try:
        raw = paired.load_evaluations(scores / "paired_eval")
    except FileNotFoundError:
        return written
    episodes = paired.episode_measures(raw)
    paired.check_pairing(episodes)
    means = paired.arm_means(episodes)
    records.atomic_write_text(
        tables / "paired_arms.csv", means.to_csv(index=False, float_format="%.6g")
    )
    written.append(tables / "paired_arms.csv")
    reference = plan["reference"]
    contrasts = [
        c
        for c in paired.contrasts_of(plan)
        if {c.arm, c.against} <= set(episodes["arm"]) and reference in set(episodes["arm"])
    ]
    if contrasts:
        planned = len(experiment.seeds)
        table = paired.contrast_rows(episodes, contrasts, reference, parents_planned=planned)
        parents = sorted(int(p) for p in episodes["parent_seed"].unique())
        records.atomic_write_text(
            tables / "paired_contrasts.csv", table.to_csv(index=False, float_format="%.6g")
        )
        records.atomic_write_text(
            tables / "paired_contrasts.md", contrasts_markdown(table, parents, planned)
        )
        records.atomic_write_text(tables / "paired_contrasts.tex", contrasts_latex(table, planned))
        written += [tables / f"paired_contrasts.{s}" for s in ("csv", "md", "tex")]
    forks = means[means["arm"] != paired.PARENT_ARM]
    if reference in set(forks["arm"]):
        written += figure(
            forks,
            reference,
            "return",
            figures / "paired_tec_return",
            "return, mean over paired episodes",
        )
        written += figure(
            forks,
            reference,
            "mean_abs_action",
            figures / "paired_tec_action",
            "mean |a| over steps and dims",
        )
    return written
