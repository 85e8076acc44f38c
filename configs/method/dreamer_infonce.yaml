# Dreamer-InfoNCE as reproduced in R2-Dreamer (docs/methods/dreamer_infonce.md; NM512/r2dreamer `rep_loss: infonce`).
_target_: baselines.dreamer_infonce.DreamerInfoNCE
name: dreamer_infonce            # id: run dirs, score files, test ids
display_name: Dreamer-InfoNCE    # the only spelling that reaches a table
loss_scales: {infonce: 1.0}      # R2 config `loss_scales.infonce: 1.0`
