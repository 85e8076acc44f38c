# TensorBoard event files in <run dir>/tensorboard, in addition to train.csv.
kind: tensorboard
log_every_n_steps: 1
