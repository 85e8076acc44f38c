# @package _global_
# The cpu-budget comparison study: every method and ablation on walker_stand, three seeds, at
# budget=cpu (20k env frames, the `cpu` model, 5k updates). Not the paper's protocol (500k
# frames, size12M, train ratio 512): its tables say so in their captions. An untrained agent
# scores ~130 on walker_stand, a random policy 140.4 and a zero-action one 114.7; R2-Dreamer's
# seeds end between ~110 and ~450 at 20k frames (README, "Results at the cpu budget").
#   make study                                # trains what is missing, then every table/figure
#   phbench-train experiment=cpu_study method=ph_dreamer seed=0   # one cell
defaults:
  - override /budget: cpu
experiment_name: cpu_study        # results/runs/cpu_study/<method>/<task>/seed<k>/
torch_threads: 1                  # two single-threaded runs on two cores beat one two-threaded run
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: r2dreamer,dreamerv3,dreamer_infonce,dreamer_pro,hrssm,ph_dreamer,ph_dreamer_wo_implicit,ph_dreamer_wo_explicit,ph_dreamer_no_freeze,ph_dreamer_coupled
      env.task: walker_stand
      seed: range(0,3)
