# @package _global_
# Ablations (docs/methods/ph_dreamer.md §7): PH-Dreamer without its implicit or its explicit branch, against
# the full model and R2-Dreamer, on the six tasks. Every run is also a Table 3 run.
#   make ablations BUDGET=smoke|cpu|paper
experiment_name: dmc_vision       # runs folder shared by table1/2/3/ablations: a run trains once
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: r2dreamer,ph_dreamer_wo_implicit,ph_dreamer_wo_explicit,ph_dreamer
      env.task: cheetah_run,walker_stand,reacher_easy,hopper_hop,walker_walk,walker_run
      seed: range(0,5)
