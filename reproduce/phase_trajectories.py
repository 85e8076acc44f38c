"""Shared probe trajectories of Table 2 (docs/metrics.md §3): record them, feed every model.

Per task: 10 evaluation-mode episodes of the final R2-Dreamer seed-0 policy are stored in
``<runs>/probe_trajectories/<task>.npz``; every complete run of the task is then fed those
sequences and its h^phys (and PH-Dreamer's x) is written to the run's ``phase_probes.npz``.
Up-to-date files are kept, so rerunning after more runs finish only probes the new ones.

python reproduce/phase_trajectories.py --runs-dir results/runs/dmc_vision
python reproduce/phase_trajectories.py --runs-dir results/runs/dmc_vision --episodes 2 \
    --max-steps 100
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from phbench import probes
from phbench.rundir import reading, records


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs-dir", type=Path, required=True, help="<runs root>/<experiment_name>")
    p.add_argument("--tasks", default=None, help="comma-separated tasks (default: all found)")
    p.add_argument("--methods", default=None, help="comma-separated method ids (default: all)")
    p.add_argument("--episodes", type=int, default=probes.EPISODES)
    p.add_argument("--max-steps", type=int, default=None, help="cut episodes (smoke budgets)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--force", action="store_true", help="rebuild even up-to-date files")
    return p


def build(
    runs_dir: Path,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    episodes: int = probes.EPISODES,
    max_steps: int | None = None,
    device: str = "cpu",
    force: bool = False,
) -> dict[str, list[Path]]:
    """Trajectories and phase probes for every task below `runs_dir`; task -> files written."""
    run_dirs = [
        path
        for path in reading.find_runs(runs_dir)
        if len(path.relative_to(runs_dir).parts) == 3 and records.is_complete(path)
    ]
    found = sorted({path.parent.name for path in run_dirs})
    written: dict[str, list[Path]] = {}
    for task in tasks or found:
        source = probes.build_trajectories(runs_dir, task, episodes, max_steps, force, device)
        if source is None:
            print(
                f"{task}: no complete {probes.SOURCE_METHOD} seed{probes.SOURCE_SEED} run; skipped"
            )
            continue
        written[task] = [source]
        for run_dir in run_dirs:
            method = run_dir.parent.parent.name
            if run_dir.parent.name != task or (methods and method not in methods):
                continue
            path = probes.probe_run(run_dir, source, force, device)
            if path is not None:
                written[task].append(path)
        print(f"{task}: {source} -> {len(written[task]) - 1} runs probed")
    return written


def main(argv: list[str] | None = None) -> dict[str, list[Path]]:
    args = parser().parse_args(argv)
    split = lambda text: [t for t in (text or "").split(",") if t] or None  # noqa: E731
    return build(
        args.runs_dir,
        split(args.tasks),
        split(args.methods),
        args.episodes,
        args.max_steps,
        args.device,
        args.force,
    )


if __name__ == "__main__":
    main()
