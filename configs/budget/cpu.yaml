# @package _global_
# Whether a method learns at all, on one CPU core in about 1.5 h: R2-Dreamer on walker_stand
# goes from 132 (untrained) to ~440 at 16k frames against 140 for a random policy (the learning
# check, `make learning-check`). Returns are far below the paper's 500k-frame protocol and every
# record says `cpu`: not a reproduction.
#
# What limits learning here is the number of updates: 16x16 batches at train ratio 128 give one
# update per 2 agent steps, 5k updates in 20k frames at ~0.8 s of wall time each, env steps
# included (bf16, fused norms, one thread). The check task is walker_stand, not cartpole_balance:
# at 10k frames (2.5k-6k updates) no method beat random on cartpole_balance, where the pole's
# response to an action is sub-pixel for several steps at 64x64 and doing nothing scores 744.
defaults:
  - override /model: cpu
budget:
  name: cpu
  env_frames: 20_000              # env frames (action repeat included): 20 walker episodes
  eval_every_frames: 4_000
  eval_episodes: 3
  checkpoint_every_frames: 4_000
  train_start_frames: 0           # updates begin once the replay holds one window
train:
  batch_size: 16
  batch_length: 16
  train_ratio: 128                # replayed steps per agent step: one update per 2 agent steps
precision: bf16-mixed             # CPU bf16 autocast (AMX)
compile_norms: true               # fused channel norm (same math; needs gcc): see README
optim:
  # R2-Dreamer's lr 4e-5 with 1000 warm-up updates is sized for ~125k updates; with ~1.2k
  # updates the reward head had not fit after 7k frames (imagined reward 0.03 against a true
  # ~0.7 per step), so the cpu budget learns faster. Not the paper's value: cpu is not a reproduction.
  lr: 3.0e-4
  warmup: 100
