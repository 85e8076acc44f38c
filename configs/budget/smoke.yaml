# @package _global_
# Proves the whole loop runs (collection, updates, both PH-Dreamer stages, evaluation, records,
# checkpoints) on 2 CPU cores in under a minute per run; says nothing about returns.
defaults:
  - override /model: tiny
budget:
  name: smoke
  env_frames: 600                 # env frames (action repeat included)
  eval_every_frames: 300          # evaluations at 0, every this many frames, and at the end
  eval_episodes: 1
  checkpoint_every_frames: 300
  train_start_frames: 0           # updates begin once the replay holds one window
env:
  time_limit: 200                 # short episodes (env frames) so evaluations take seconds
  shadows: false                  # plainer frames, ~4x cheaper to render in software GL
  antialias: false
train:
  batch_size: 4
  batch_length: 16
  train_ratio: 16                 # one update per 4 agent steps
