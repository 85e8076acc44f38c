# @package _global_
# Proves the loop runs end to end on 2 CPU cores in about a minute; says nothing about returns.
defaults:
  - override /model: tiny
budget:
  name: smoke
  env_frames: 2_000               # env frames (action repeat included)
  eval_every_frames: 1_000        # evaluations at 0, every this many frames, and at the end
  eval_episodes: 1
  checkpoint_every_frames: 1_000
train:
  batch_size: 4
  batch_length: 16
  train_ratio: 32
