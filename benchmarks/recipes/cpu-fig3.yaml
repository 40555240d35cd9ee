# The paper's Fig. 3 network at the cpu recipe's 64 px, over the cpu recipe's training: what
# the pointer network replaced there (docs/recipes.md, "Network"), the one thing changed.
#   handeye train DATA --preset cpu --config benchmarks/recipes/cpu-fig3.yaml --out RUN
# Pool strides (2, 2, 2), not the paper's (3, 3, 2), keep the map where v_t joins at 8x8
# (src/handeye/model/config.py); the pointer network's own settings are off.
name: cpu-fig3
model:
  architecture: fig3
  filters: 64
  pool_strides: [2, 2, 2]
  forward_model: mlp
  dense_readout: false
  dense_tiebreak: 0.0
pointer_jitter: 0.0
dense_points: 0
