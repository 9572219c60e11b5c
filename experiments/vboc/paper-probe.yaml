# The probe set of the counterexample loop (experiments/train/fatrop.yaml's loop.probe): problems drawn
# to find where the kernel over-estimates (seed 2601; near-wall share 0.33); its counterexamples become
# training data, so it is never the test set.
name: paper-probe
seed: 2601
problems: 10000
shard_size: 500
root: data/vboc
platform: alpha-ted6r
ocp: {horizon: 25, dt: 0.04, substeps: 2, retries: 2}
sampling: {b_max: 2.0, near_wall_share: 0.33, near_wall_gap: 0.1}
