# @package _global_
# Table 3 (docs/metrics.md §4-§6): TEC and MSJ of the final evaluation, normalised per task by
# R2-Dreamer. Five of its methods are Table 1 runs (same folder, trained once); the two
# ablations are added. Dreamer-InfoNCE has no Table 3 row.
#   make table3 BUDGET=smoke|cpu|paper
experiment_name: dmc_vision       # runs folder shared by table1/2/3/ablations: a run trains once
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: hrssm,dreamerv3,dreamer_pro,r2dreamer,ph_dreamer_wo_implicit,ph_dreamer_wo_explicit,ph_dreamer  # paper row order
      env.task: cheetah_run,walker_stand,reacher_easy,hopper_hop,walker_walk,walker_run
      seed: range(0,5)
