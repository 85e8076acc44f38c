# @package _global_
# One run that visibly learns an easy task (cartpole_balance) on a 2-core CPU in about an hour
# (issue 2's learning check). Returns are far below the paper's 500k-frame protocol and every
# record says `cpu`; this is not a reproduction.
defaults:
  - override /model: cpu
budget:
  name: cpu
  env_frames: 20_000              # env frames (action repeat included)
  eval_every_frames: 3_000
  eval_episodes: 3
  checkpoint_every_frames: 3_000
train:
  batch_size: 16
  batch_length: 32
  train_ratio: 64                 # replayed steps per agent step: one update per 8 agent steps
precision: bf16-mixed             # CPU bf16 autocast (AMX)
optim:
  # R2-Dreamer's lr 4e-5 with 1000 warm-up updates is sized for ~125k updates; with ~1.2k
  # updates the reward head had not fit after 7k frames (imagined reward 0.03 against a true
  # ~0.7 per step), so the cpu budget learns faster. Not the paper's value: cpu is not a reproduction.
  lr: 3.0e-4
  warmup: 100
