"""Table 2: log phase volume of R2-Dreamer and PH-Dreamer per task group, and its reduction.

The runs are Table 1's (configs/experiment/table2.yaml shares its runs folder). Unless
--no-run, the shared probe trajectories are built after the sweep (phase_trajectories.py);
smoke budgets record fewer, shorter episodes (--probe-episodes, --probe-max-steps).

python reproduce/table2.py --budget smoke
python reproduce/table2.py --budget paper --no-run   # table from existing records and probes
"""

from __future__ import annotations

import _sweep
import phase_trajectories

# Smoke runs are short and the tiny model has D/4 = 16 h^phys units: a few short episodes give
# enough states for the 16 principal components, in seconds.
SMOKE_PROBES = {"episodes": 2, "max_steps": 100}


def probe(args, plan: _sweep.Plan) -> None:
    """Build the shared probe trajectories and feed them to every complete run of the plan."""
    small = SMOKE_PROBES if plan.budget == "smoke" else {}
    phase_trajectories.build(
        plan.runs_dir,
        plan.tasks,
        plan.methods,
        episodes=args.probe_episodes or small.get("episodes", phase_trajectories.probes.EPISODES),
        max_steps=args.probe_max_steps or small.get("max_steps"),
    )


def build(chosen, args, plan: _sweep.Plan) -> list:
    built = _sweep.tables_of(args, plan, chosen, ["table2_phase_volume"])
    return _sweep.write_tables(args, plan, built)


def main(argv: list[str] | None = None) -> list:
    p = _sweep.parser(__doc__.splitlines()[0], "table2")
    p.add_argument("--probe-episodes", type=int, default=None, help="default 10 (smoke: 2)")
    p.add_argument("--probe-max-steps", type=int, default=None, help="default: whole episodes")
    args = p.parse_args(argv)
    plan = _sweep.make_plan(args, default_methods=("r2dreamer", "ph_dreamer"))
    _sweep.run_sweep(args, plan)
    if not args.no_run:
        probe(args, plan)  # before loading: the exported scores then hold the shared LPV
    return build(_sweep.load(args, plan), args, plan)


if __name__ == "__main__":
    main()
