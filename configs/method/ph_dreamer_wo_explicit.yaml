# PH-Dreamer without the explicit branch (docs/methods/ph_dreamer.md §7, G26): no energy model and no
# constraints (lambda_e = lambda_s = 0); the implicit branch and the two-stage freeze stay.
defaults:
  - ph_dreamer
  - _self_
name: ph_dreamer_wo_explicit
display_name: PH-Dreamer w/o Explicit
explicit: false
