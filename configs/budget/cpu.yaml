# @package _global_
# A run that visibly learns an easy task on a 2-core CPU in about two hours (issue 2's learning
# check); returns are far below the paper's 500k-frame protocol and are labelled `cpu`.
defaults:
  - override /model: small
budget:
  name: cpu
  env_frames: 40_000              # env frames (action repeat included)
  eval_every_frames: 4_000
  eval_episodes: 5
  checkpoint_every_frames: 4_000
train:
  batch_size: 16
  batch_length: 32
  train_ratio: 64                 # replayed steps per agent step: one update per 8 agent steps
precision: bf16-mixed             # CPU bf16 autocast (AMX); halves the update time here
