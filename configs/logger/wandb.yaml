# Weights & Biases, in addition to train.csv: run files in <run dir>/wandb. Offline by default,
# since training hosts may have no network; `wandb sync <run dir>/wandb/offline-run-*` uploads a
# run later. Needs the optional extra: pip install -e '.[wandb]'.
kind: wandb
mode: offline                     # offline | online
project: phbench                  # the W&B project a synced run lands in
