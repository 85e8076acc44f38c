# SLURM through hydra-submitit-launcher: one job per (method, task, seed) of a sweep.
#   phbench-train experiment=table1 budget=paper hydra/launcher=slurm \
#     hydra.launcher.partition=gpu hydra.launcher.timeout_min=2880
# A job killed by preemption or its time limit is requeued (up to max_num_timeout times) and
# resumes from its run dir's checkpoints/last.ckpt; relaunching the sweep finishes the rest.
defaults:
  - submitit_slurm

partition: null                   # null: the cluster's default partition
timeout_min: 1440                 # minutes per job before SLURM stops (and submitit requeues) it
gpus_per_node: 1                  # one agent per GPU (budget=paper uses CUDA fp16 AMP)
cpus_per_task: 16                 # 16 training env workers of budget=paper
mem_gb: 64                        # replay of 500k 64x64 frames (~6 GB) + env workers + headroom
max_num_timeout: 10               # requeues after a time-out; each resumes from last.ckpt
signal_delay_s: 120               # submitit requeues on USR1, this long before the limit
array_parallelism: 64             # jobs of the sweep running at once
submitit_folder: ${hydra.sweep.dir}/.submitit/%j  # submitit's logs, outside every run folder
