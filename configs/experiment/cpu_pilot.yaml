# @package _global_
# Which second task the cpu study adds: one R2-Dreamer seed on each candidate task at
# budget=cpu, read against a random policy on the same task (results/trivial_policies/<task>.csv).
# The task whose final return is the largest multiple of random's joins cpu_study (same methods
# and seeds) if that multiple is at least 2 (phbench.report.pilot).
#   make pilot                                # trains what is missing, then pilot.csv
#   phbench-train experiment=cpu_pilot env.task=cheetah_run   # one run
defaults:
  - override /budget: cpu
experiment_name: cpu_pilot        # results/runs/cpu_pilot/r2dreamer/<task>/seed0/
torch_threads: 1
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: r2dreamer
      env.task: cheetah_run,walker_walk,reacher_easy
      seed: "0"
