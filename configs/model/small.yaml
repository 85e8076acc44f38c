# A small size for CPU benchmarks and the cpu budget: deter 512, hidden 128, units 128, CNN depth 8.
name: small
units: 128
encoder: {depth: 8, mults: [2, 3, 4, 4], kernel: 5}    # E = 512
rssm: {stoch: 32, classes: 16, deter: 512, hidden: 128, blocks: 8, img_layers: 2, obs_layers: 1, unimix: 0.01}
behavior: {horizon: 15, gamma_horizon: 333, lam: 0.95, entropy: 3.0e-4, slow_fraction: 0.02}
