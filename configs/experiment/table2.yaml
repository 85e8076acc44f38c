# @package _global_
# Table 2 (docs/metrics.md §3): log phase volume of R2-Dreamer and PH-Dreamer on the shared probe
# trajectories. The runs are those of Table 1 (same folder), so after `make table1` this
# sweep trains nothing; then reproduce/phase_trajectories.py feeds every model the same
# episodes of the R2-Dreamer seed-0 policy.
#   make table2 BUDGET=smoke|cpu|paper
experiment_name: dmc_vision       # runs folder shared by table1/2/3/ablations: a run trains once
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: r2dreamer,ph_dreamer
      env.task: cheetah_run,walker_stand,reacher_easy,hopper_hop,walker_walk,walker_run
      seed: range(0,5)
