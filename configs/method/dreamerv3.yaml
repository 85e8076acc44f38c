# DreamerV3 as reproduced in the R2-Dreamer code base (docs/methods/dreamerv3.md): pixel decoder, MSE.
_target_: baselines.dreamerv3.DreamerV3
name: dreamerv3
display_name: DreamerV3
loss_scales: {image: 1.0}        # R2 config `recon: 1.0`
