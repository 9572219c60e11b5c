# The quick pipeline's probe set (its counterexamples become training data): 400 problems, seed 11.
name: quick-probe
seed: 11
problems: 400
shard_size: 100
root: data/vboc
platform: alpha-ted6r
ocp: {horizon: 25, dt: 0.04, substeps: 2, retries: 2}
sampling: {b_max: 2.0, near_wall_share: 0.33, near_wall_gap: 0.1}
