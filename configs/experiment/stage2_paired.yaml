# @package _global_
# The paired stage-2 experiment (docs/protocol.md §8, docs/metrics.md §14): does PH-Dreamer's
# energy-guided actor save energy at equal return? Four PH-Dreamer parents train stage 1 on
# walker_stand at budget=cpu and end right after the checkpoint pair kept at their stage-2 start
# (16k of the 20k frames; the budget stays 20k, so stage 2 starts where cpu_study's does). From
# each parent's pair the arms below fork stage 2; every fork and every parent's pair is then
# evaluated on the same 20 start states with the same latent noise (reproduce/paired_eval.py).
#   make paired                                   # parents, forks, evaluations, tables, figures
#   phbench-train experiment=stage2_paired seed=0 # one parent
defaults:
  - override /budget: cpu
experiment_name: stage2_paired    # results/runs/stage2_paired/ph_dreamer/walker_stand/seed<k>/
torch_threads: 1
stop_after_frames: 16_000         # a parent ends at its kept stage-2 pair
paired:                           # read by reproduce/paired.py; no part of any run's computation
  frames: 16_000                  # the pair every arm forks from
  eval_episodes: 20               # paired evaluation: episodes per run, env seeds 0..n-1
  reference: frozen               # arm every contrast is taken against (mean of its fork seeds)
  arms:                           # name: fork seeds and overrides
    frozen:                       # freeze, multipliers stay 0: the reference, its seeds the A/A null
      fork_seeds: [0, 1]
      overrides: [method.constraints.dual_lr=0]
    paper:                        # PH-Dreamer's stage 2 (margin 0.1, dual_lr 0.01)
      fork_seeds: [0]
      overrides: []
    strong:
      fork_seeds: [0]
      overrides: [method.constraints.margin=0.5, method.constraints.dual_lr=0.1]
    action_l2:                    # the physics-free control at strong's dose
      fork_seeds: [0]
      overrides: [method.constraints.kind=action_l2, method.constraints.margin=0.5, method.constraints.dual_lr=0.1]
    r2_continue:                  # the world model keeps training, no constraints: R2-Dreamer's last 20%
      fork_seeds: [0]
      overrides: [method.freeze_world_model=false, method.constraints.dual_lr=0]
  primary:                        # the only contrasts with a detection claim (docs/metrics.md §14)
    - {arm: strong, against: frozen, measures: [tec]}
    - {arm: paper, against: r2_continue, measures: [tec, return]}
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: ph_dreamer
      env.task: walker_stand
      seed: range(0,4)
