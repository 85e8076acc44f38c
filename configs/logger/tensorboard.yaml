# TensorBoard event files in <run dir>/tensorboard, in addition to train.csv.
kind: tensorboard
