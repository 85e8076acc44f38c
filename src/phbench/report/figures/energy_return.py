"""Energy against return: TEC and MSJ of every run's final evaluation against its return, and
their correlations over the runs."""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd
from matplotlib.figure import Figure

from phbench.report import catalog
from phbench.report.selection import Selection


def energy_and_returns(
    selection: Selection, methods: Sequence[str], tasks: Sequence[str]
) -> pd.DataFrame:
    """Per run: final return, TEC work, TEC (work + heat) and MSJ of the final evaluation."""
    rows = selection.eval_rows(methods)
    rows = rows[rows["task"].isin(tasks)]
    if rows.empty:
        return pd.DataFrame(columns=["method", "task", "seed", "return", "tec", "msj"])
    last = rows.groupby(["method", "task", "seed"])["env_frames"].transform("max")
    final = rows[rows["env_frames"] == last].assign(tec=lambda f: f["tec_work"] + f["tec_heat"])
    keys = ["method", "task", "seed"]
    return final.groupby(keys)[["return", "tec_work", "tec", "msj"]].mean().reset_index()


def energy_correlations(energy: pd.DataFrame) -> dict[str, float]:
    """Pearson r over runs: TEC work with MSJ, and TEC and MSJ with the final return."""
    finite = energy.dropna(subset=["return", "tec_work", "tec", "msj"])
    if len(finite) < 3:
        return {}
    r = finite[["return", "tec_work", "tec", "msj"]].corr()
    return {
        "tec_work_msj": float(r.loc["tec_work", "msj"]),
        "tec_return": float(r.loc["tec", "return"]),
        "msj_return": float(r.loc["msj", "return"]),
    }


def energy_vs_return_figure(energy: pd.DataFrame, methods: Sequence[str], title: str) -> Figure:
    """TEC and MSJ of every run's final evaluation against its return, one colour per method,
    so a reader sees whether low energy is efficiency or inactivity; the title gives the
    correlations over the runs (`energy_correlations`)."""
    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, column, label in ((axes[0], "tec", "TEC (work + heat)"), (axes[1], "msj", "MSJ")):
        for method in methods:
            part = energy[energy["method"] == method]
            if len(part):
                ax.scatter(
                    part["return"],
                    part[column],
                    s=22,
                    color=catalog.method_colour(method),
                    label=catalog.display_name(method),
                )
        ax.set_xlabel("final return (mean over the final evaluation's episodes)")
        ax.set_ylabel(label)
    r = energy_correlations(energy)
    detail = (
        f"Pearson r over {len(energy)} runs: TEC work-MSJ {r['tec_work_msj']:.2f}, TEC-return "
        f"{r['tec_return']:.2f}, MSJ-return {r['msj_return']:.2f}"
        if r
        else ""
    )
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 5), fontsize=8)
    fig.suptitle(f"{title}\n{detail}", fontsize=9)
    return fig
