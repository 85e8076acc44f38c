"""What a run does differently from the papers and the reference code: one line each, with the
document that explains it, written into every run's manifest (`manifest.write_manifest`)."""

from __future__ import annotations

import importlib

from omegaconf import DictConfig

# Departures of the shared backbone, common to every method; each method module adds its own in
# `DEVIATIONS`.
BACKBONE_DEVIATIONS: tuple[str, ...] = (
    "evaluation envs are seeded apart from the training envs (the reference seeds both with "
    "seed + worker): docs/backbone.md §14",
    "one more evaluation after the last update, at exactly the budget: docs/backbone.md §14",
    "replay latents are stored as float16 deter and the class index of each stochastic group: "
    "docs/backbone.md §14",
    "imagination weights w_tau include j = 0 (the R2 code), where the paper writes "
    "prod_{1..t}: docs/backbone.md §14",
)


def run_deviations(cfg: DictConfig) -> list[str]:
    """The backbone's lines, the method module's `DEVIATIONS` (module of `method._target_`), and
    a line for any budget other than the paper's."""
    module = importlib.import_module(cfg.method._target_.rpartition(".")[0])
    lines = [*BACKBONE_DEVIATIONS, *getattr(module, "DEVIATIONS", ())]
    if cfg.budget.name != "paper":
        lines.append(
            f"budget={cfg.budget.name} is not the paper's protocol (frames, model size, train "
            "ratio and, at cpu, learning rate and warm-up): docs/protocol.md §1"
        )
    return lines
