# PH-Dreamer without the implicit branch (docs/methods/ph_dreamer.md §7, G26): no phi_phys, H_phi, J, R, G,
# no L_PH; the energy model, stage 2 and its constraints are unchanged.
defaults:
  - ph_dreamer
  - _self_
name: ph_dreamer_wo_implicit
display_name: PH-Dreamer w/o Implicit
implicit: false
