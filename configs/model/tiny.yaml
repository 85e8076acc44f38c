# Tests and the smoke budget only: every module present, sizes minimal. Says nothing about returns.
name: tiny
units: 32
encoder: {depth: 4, mults: [2, 3, 4, 4], kernel: 3}    # E = 256
rssm: {stoch: 8, classes: 8, deter: 64, hidden: 32, blocks: 4, img_layers: 2, obs_layers: 1, unimix: 0.01}
behavior: {horizon: 15, gamma_horizon: 333, lam: 0.95, entropy: 3.0e-4, slow_fraction: 0.02}
