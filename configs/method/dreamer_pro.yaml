# DreamerPro as reproduced in R2-Dreamer (docs/methods/dreamer_pro.md; NM512/r2dreamer config `dreamer_pro`).
_target_: baselines.dreamer_pro.DreamerPro
name: dreamer_pro                 # id: run dirs, score files, test ids
display_name: DreamerPro          # the only spelling that reaches a table
num_prototypes: 2500              # K prototypes
proto_dim: 32                     # P: prototype / projection width
temperature: 0.1                  # tau of the prototype softmax
sinkhorn_eps: 0.05                # R2 reproduction; the original DMC config uses 0.0125
sinkhorn_iters: 3
ema_fraction: 0.05                # EMA of target encoder and obs projection, every update
freeze_prototypes_updates: 10_000 # updates with the prototype gradient zeroed
warm_up: 1                        # leading time steps left out of the prototype scores
shift_pad: 3                      # random shift: replicate pad and max offset, px
loss_scales: {swav: 1.0, temp: 1.0, norm: 1.0}
