# @package _global_
# Table 1 of the paper (docs/metrics.md §1-§2): six methods x the six DMC-vision tasks x five seeds.
# The budget is chosen separately, and also sets the model size:
#   make table1 BUDGET=smoke|cpu|paper
#   phbench-train experiment=table1 budget=paper [hydra/launcher=slurm]
# Fewer seeds from the command line replace the sweep's: phbench-train experiment=table1 seed=0
experiment_name: dmc_vision       # runs folder shared by table1/2/3/ablations: a run trains once
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: dreamerv3,dreamer_infonce,hrssm,dreamer_pro,r2dreamer,ph_dreamer  # paper row order
      env.task: cheetah_run,walker_stand,reacher_easy,hopper_hop,walker_walk,walker_run  # columns
      seed: range(0,5)            # 0..4; the paper says "several seeds", we use five
