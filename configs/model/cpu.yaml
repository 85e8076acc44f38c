# The cpu budget's model: deter 256, hidden 64, units 64, CNN depth 8 (about 4x fewer GRU
# FLOPs than `small`), so a 2-core CPU gets thousands of updates in an hour.
name: cpu
units: 64
encoder: {depth: 8, mults: [2, 3, 4, 4], kernel: 5}    # E = 512
rssm: {stoch: 32, classes: 16, deter: 256, hidden: 64, blocks: 8, img_layers: 2, obs_layers: 1, unimix: 0.01}
behavior: {horizon: 15, gamma_horizon: 333, lam: 0.95, entropy: 3.0e-4, slow_fraction: 0.02}
