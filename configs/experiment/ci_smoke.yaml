# @package _global_
# The reduced grid of the end-to-end test (tests/integration/test_reproduce_e2e.py): two methods
# x two tasks x one seed, with budget=smoke. Proves sweep -> records -> table -> figure; says
# nothing about returns.
#   phbench-train experiment=ci_smoke budget=smoke hydra/launcher=submitit_local
experiment_name: ci_smoke
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: r2dreamer,dreamerv3
      env.task: cheetah_run,walker_walk
      seed: "0"
