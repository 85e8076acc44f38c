# PH-Dreamer with the implicit branch coupled to the RSSM (docs/methods/ph_dreamer.md G1): as the paper writes
# L_PH, both of its inputs are under stop-gradient, so the shadow transition cannot change the
# agent; here its gradient reaches h^phys (and through it the RSSM). Everything else as ph_dreamer.
defaults:
  - ph_dreamer
  - _self_
name: ph_dreamer_coupled
display_name: PH-Dreamer coupled
ph:
  grad_into_rssm: true
