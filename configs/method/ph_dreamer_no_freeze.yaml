# PH-Dreamer whose world model keeps training in stage 2 (docs/methods/ph_dreamer.md §7): stage 2's
# constraints and dual ascent exactly as ph_dreamer, but the world model, PH module and energy
# model train throughout, so a comparison separates the constraints' effect from the freeze's.
defaults:
  - ph_dreamer
  - _self_
name: ph_dreamer_no_freeze
display_name: PH-Dreamer no freeze
freeze_world_model: false
