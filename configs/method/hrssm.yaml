# HRSSM's representation learning on the shared backbone (docs/methods/hrssm.md; bit1029public/HRSSM).
_target_: baselines.hrssm.HRSSM
name: hrssm                       # id: run dirs, score files, test ids
display_name: HRSSM               # the only spelling that reaches a table
mask_ratio: 0.5                   # fraction of grid cells masked per time block (`mask_ratio`)
patch_size: 10                    # px; 64 // 10 = 6x6 grid (`patch_size`)
mask_block: 4                     # consecutive time steps sharing one mask (`block_size`)
cont_dim: 32                      # width of the continuous head W_c (`dyn_cont_stoch_size`)
ema_fraction: 0.05                # target encoder and RSSM EMA per update (`encoder_tau`, `dynamics_tau`)
simsr_discount: 0.99              # gamma of the bisimulation target (`simsr_discount`)
loss_scales: {mbr: 1.0, simsr: 1.0}  # `mbr_scale`, `simsr_scale`
