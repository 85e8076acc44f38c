# PH-Dreamer (docs/methods/ph_dreamer.md): R2-Dreamer + implicit PH shadow transition + explicit energy
# model + stage-2 Lagrangian constraints. [ours] values are listed in docs/methods/ph_dreamer.md (G1-G26).
_target_: phbench.ph_dreamer.PHDreamer
name: ph_dreamer                 # id: run dirs, score files, test ids
display_name: PH-Dreamer         # the only spelling that reaches a table
barlow_lambda: 5.0e-4            # off-diagonal weight of the Barlow-Twins loss, as r2dreamer
implicit: true                   # card §1: shadow transition on h^phys (false: w/o Implicit)
explicit: true                   # card §2-§4: energy model + constraints (false: w/o Explicit)
stage2_fraction: 0.8             # budget fraction where stage 2 begins (G16; 400k of 500k)
freeze_world_model: true         # stage 2 freezes world model + energy model (the paper's fine-tuning)
ph:
  state_dim: 32                  # N = 16 coordinates + 16 momenta (G3); h^phys = deter[:D//4] (G4)
  hidden: 128                    # H_phi: MLP N-128-128-1, SiLU (G2)
  lambda_max: 1.0                # curriculum weight ceiling of L_PH (G7)
  anneal_fraction: 0.2           # linear 0 -> lambda_max over this budget fraction (100k of 500k)
  grad_into_rssm: false          # true only for the G1 sensitivity run (input-side sg removed)
energy:
  history: 4                     # k frames of qpos ending at t (G10)
  hidden: 128                    # V, L: c(q)-128-128-out; G, D: one hidden layer (G14)
  tcn_channels: 64               # momentum TCN channels
  action_hidden: 64              # phi: A-64-A
  decay: 0.99                    # EMA rate of the energy / dq normalisers (G15)
constraints:
  kind: energy                   # energy: C_energy + C_smooth (Eqs. 7-8) | action_l2: mean ||a||^2, the physics-free control
  samples: 1024                  # replay posterior states per update with a valid q history (G18)
  calibration_updates: 1000      # at most this many updates with lambda = 0 at stage-2 start (G17)
  calibration_fraction: 0.1      # ... and at most this fraction of the stage-2 frames
  dual_lr: 0.01                  # eta_lambda of the projected dual ascent (G17)
  margin: 0.1                    # eps = Cbar / mean|C| - margin on C / mean|C| (G17)
  lambda_cap: 10.0               # projected dual ascent onto [0, lambda_cap] (G17)
  log_sample_action: true        # also log C for a policy sample (the constraints use the mean, G19; one more HVP)
loss_scales:
  barlow: 0.05                   # R2 config loss_scales.barlow
  ph: 1.0                        # L_PH, times the curriculum weight lambda_PH(s)
  energy: 1.0                    # L_energy = L_H + L_q + L_p (G11)
  constraints: 1.0               # the Lagrangian terms (their weights are the multipliers)
