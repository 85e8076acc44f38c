# R2-Dreamer (docs/methods/r2dreamer.md); values from the official config (NM512/r2dreamer).
_target_: baselines.r2dreamer.R2Dreamer
name: r2dreamer                  # id: run dirs, score files, test ids
display_name: R2-Dreamer         # the only spelling that reaches a table
barlow_lambda: 5.0e-4            # off-diagonal weight of the Barlow-Twins loss
loss_scales: {barlow: 0.05}
