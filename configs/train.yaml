# phbench-train: one agent on one task. Everyday use:
#   phbench-train method=ph_dreamer env.task=cheetah_run budget=cpu
defaults:
  - _self_
  - method: r2dreamer
  - env: dmc_vision
  - model: size12m
  - budget: smoke                 # smoke | cpu | paper (also chooses model, batch, train ratio)
  - logger: csv                   # csv | tensorboard
  - experiment: null
  - optional local: default       # git-ignored per-machine overrides (configs/local/default.yaml)

seed: 0
deterministic: false
experiment_name: adhoc
device: auto                      # auto | cpu | cuda
precision: "32"                   # 32 | bf16-mixed (CPU or GPU) | 16-mixed (CUDA; the reference's AMP)
cpu_bf16: auto                    # auto | native | emulated: bf16-mixed's CPU matmuls and convolutions (phbench.cpu_bf16)
compile_norms: false              # fuse the encoder's channel norms with torch.compile (same math, faster)
compile: false                    # compile each update's losses and gradients (phbench.compiled; CUDA graphs on CUDA)
torch_threads: 1                  # CPU intra-op threads; null = torch's default (all cores): docs/protocol.md §1
resume: true                      # rerunning the same command resumes from checkpoints/last.ckpt
keep_checkpoints: []              # env-frame counts whose checkpoint pair is kept (checkpoints/kept/frames-<N>/; methods add their stage starts)
stop_after_frames: null           # end the process at the first update boundary at or past this many env frames (resumable; schedules unchanged)
logger:                           # the logger group (configs/logger/) adds its kind
  log_every: 1                    # updates per train.csv row; the row holds their means

train:
  batch_size: ???                 # sequences per update (budget sets it)
  batch_length: 64                # T: steps per sequence (+1 context step, docs/backbone.md §2)
  train_ratio: ???                # replayed steps per agent step (R2-Dreamer's convention)
  replay_capacity: 500_000        # transitions, FIFO
  env_num: 1                      # parallel training envs (subprocess workers when > 1)
  eval_env_num: 1                 # parallel evaluation envs

optim:                            # LaProp + AGC, docs/backbone.md §9
  lr: 4.0e-5
  betas: [0.9, 0.999]
  eps: 1.0e-20
  warmup: 1000                    # updates of linear learning-rate warm-up
  agc: 0.3                        # adaptive gradient clipping ratio
  agc_pmin: 1.0e-3

kl_free: 1.0                      # free bits of both KL terms (nats)
loss_scales:                      # backbone scales (docs/backbone.md §6-§8); methods add theirs
  dyn: 1.0
  rep: 0.1
  reward: 1.0
  cont: 1.0
  policy: 1.0
  value: 1.0
  repval: 0.3

run_name: ${method.name}/${env.task}/seed${seed}
hydra:
  run: {dir: "results/runs/${experiment_name}/${run_name}"}
  sweep: {dir: "results/runs/${experiment_name}", subdir: "${run_name}"}
  job: {chdir: false}
  # phbench-train writes .hydra/config.yaml itself, after checking that the run dir holds no
  # run of another config (Hydra would overwrite it before the check).
  output_subdir: null
