# @package _global_
# The cpu-budget comparison study (docs/protocol.md §1): every method and ablation on
# walker_stand, three seeds, budget=cpu. Not the paper's protocol; its tables say so.
#   make study                                                    # what is missing, then tables
#   phbench-train experiment=cpu_study method=ph_dreamer seed=0   # one cell
defaults:
  - override /budget: cpu
experiment_name: cpu_study        # results/runs/cpu_study/<method>/<task>/seed<k>/
torch_threads: 1                  # two runs at a time, one thread each (docs/protocol.md §1)
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: r2dreamer,dreamerv3,dreamer_infonce,dreamer_pro,hrssm,ph_dreamer,ph_dreamer_wo_implicit,ph_dreamer_wo_explicit,ph_dreamer_no_freeze,ph_dreamer_coupled
      env.task: walker_stand
      seed: range(0,3)
