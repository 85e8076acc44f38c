# R2-Dreamer's 400M size (docs/backbone.md §13).
name: size400m
units: 1536                       # MLP width of heads, actor, critic
encoder: {depth: 96, mults: [2, 3, 4, 4], kernel: 5}   # E = 64 * depth = 6144 at 64x64
rssm:
  stoch: 32                      # categorical groups S
  classes: 96                    # classes per group K
  deter: 12288                    # GRU state D
  hidden: 1536                    # GRU input projections and prior/posterior MLPs
  blocks: 8                      # block-GRU blocks G
  img_layers: 2                  # prior MLP layers
  obs_layers: 1                  # posterior MLP layers
  unimix: 0.01                   # uniform mixture of the categorical
behavior: {horizon: 15, gamma_horizon: 333, lam: 0.95, entropy: 3.0e-4, slow_fraction: 0.02}
