# @package _global_
# One run per method that visibly learns an easy task (cartpole_balance) on one CPU core in
# under an hour, so two runs share this 2-core machine (issues 2-4's learning checks). Returns
# are far below the paper's 500k-frame protocol and every record says `cpu`: not a reproduction.
#
# What limits learning here is the number of updates, not env frames: 20k frames at train
# ratio 64 with 16x32 batches gave ~1.2k updates, and R2-Dreamer's eval return fell below a
# random policy's. This budget trades batch length for updates: 16x16 batches at train ratio 128
# give 2.5k updates in 10k frames at ~0.8 s each (bf16, one thread).
defaults:
  - override /model: cpu
budget:
  name: cpu
  env_frames: 10_000              # env frames (action repeat included)
  eval_every_frames: 2_500
  eval_episodes: 3
  checkpoint_every_frames: 2_500
  train_start_frames: 0           # updates begin once the replay holds one window
train:
  batch_size: 16
  batch_length: 16
  train_ratio: 128                # replayed steps per agent step: one update per 2 agent steps
precision: bf16-mixed             # CPU bf16 autocast (AMX)
compile_norms: true               # fused channel norm: ~30% off a bf16 update here (needs gcc)
optim:
  # R2-Dreamer's lr 4e-5 with 1000 warm-up updates is sized for ~125k updates; with ~1.2k
  # updates the reward head had not fit after 7k frames (imagined reward 0.03 against a true
  # ~0.7 per step), so the cpu budget learns faster. Not the paper's value: cpu is not a reproduction.
  lr: 3.0e-4
  warmup: 100
