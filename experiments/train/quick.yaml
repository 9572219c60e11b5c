# A smoke-test sweep on the `quick` dataset (2,000 problems): under a minute on 2 cores.
# Dataset first: vk generate --config quick
# 1,600 training labels are far too few for a kernel to fly with (median relative error ~25 %
# after calibration, measured here); the shipped kernel comes from `paper.yaml`.
name: quick
dataset: quick                 # a VBOC preset (its folder follows from the config hash) or a dataset folder
split: {val: 0.1, test: 0.1, seed: 0}
model: {width: 256, depth: 2, activation: gelu, output: exp, features: physics}
optim: {epochs: 200, batch_size: 64, lr: 2.0e-3, loss: log, overestimate_weight: 4.0, calibrate: 0.02}
trials:
  - {name: physics-256}
  - {name: raw-256, model: {features: raw}}
threads_per_trial: 1
slice_points: 21
selection: {alpha: 0.05, max_overestimation: 0.05}   # 214 validation samples: 1 % would be 2 samples
# The promotion gate (loose: a quick kernel is far from the paper's targets, see experiments/train/fatrop.yaml)
# and the counterexample loop of `vk pipeline --config quick`.
gate: {alpha: 0.05, max_heldout_overestimation: 0.1, max_falsesafe: 0.2, max_median_rel_error: 0.6, certify: quick-test}
loop: {rounds: 1, probe: quick-probe, boundary: 100, near_walls: 100}
mlflow: {experiment: vk-kernel, registered_model: vk-kernel, alias: champion}
