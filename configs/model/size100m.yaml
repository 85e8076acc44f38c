# R2-Dreamer's 100M size (docs/backbone.md §13).
name: size100m
units: 768                       # MLP width of heads, actor, critic
encoder: {depth: 48, mults: [2, 3, 4, 4], kernel: 5}   # E = 64 * depth = 3072 at 64x64
rssm:
  stoch: 32                      # categorical groups S
  classes: 48                    # classes per group K
  deter: 6144                    # GRU state D
  hidden: 768                    # GRU input projections and prior/posterior MLPs
  blocks: 8                      # block-GRU blocks G
  img_layers: 2                  # prior MLP layers
  obs_layers: 1                  # posterior MLP layers
  unimix: 0.01                   # uniform mixture of the categorical
behavior: {horizon: 15, gamma_horizon: 333, lam: 0.95, entropy: 3.0e-4, slow_fraction: 0.02}
