# @package _global_
# The paper's protocol (docs/backbone.md §2, §12): 500k env frames, size12M, train ratio 512,
# 16 training envs, 10 evaluation episodes every 10k frames. GPU hosts only.
defaults:
  - override /model: size12m
budget:
  name: paper
  env_frames: 500_000             # env frames = the paper's "500k steps" (action repeat 2)
  eval_every_frames: 10_000
  eval_episodes: 10
  checkpoint_every_frames: 10_000
  # No extra initial collection: one 65-step window in each of 16 streams is already ~2.1k
  # env frames of the initial actor before the first update, as in the reference (§1.2).
  train_start_frames: 0
train:
  batch_size: 16
  batch_length: 64
  train_ratio: 512
  env_num: 16
  eval_env_num: 10
logger:
  log_every: 100                  # 1.25k rows of means over ~125k updates
precision: 16-mixed               # the reference's fp16 AMP on CUDA (ignored on CPU)
