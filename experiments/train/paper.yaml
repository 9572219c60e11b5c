# The shipped kernel's sweep: the paper dataset (201,000 problems, vk generate --config paper),
# the paper's network (2 x 512, GELU) on physics features with three weights of over-estimation,
# and the paper's raw-input network as the baseline.  Two trials run at a time on 2 cores
# (one thread each).
name: paper
dataset: paper
split: {val: 0.1, test: 0.1, seed: 0}
model: {width: 512, depth: 2, activation: gelu, output: exp, features: physics}
optim:
  epochs: 150
  batch_size: 1024
  lr: 1.0e-3
  lr_schedule: cosine
  weight_decay: 1.0e-5        # L2 on the weights: calibrated median 4.9 % against 5.5 % without (measured)
  loss: log                   # squared error of log phi: relative errors
  overestimate_weight: 16.0   # over-estimates cost 16x: the MPC's safety depends on them
  calibrate: 0.008            # then scale phi down until <= 0.8 % of validation samples over-estimate at alpha = 5 %
  calibrate_alpha: 0.05
trials:
  - {name: physics-w16}
  - {name: physics-w32, optim: {overestimate_weight: 32.0}}
  - {name: physics-w4, optim: {overestimate_weight: 4.0}}
  - {name: raw-w16, model: {features: raw}}
threads_per_trial: 1
slice_points: 41
selection: {alpha: 0.05, max_overestimation: 0.01}
mlflow: {experiment: vk-kernel, registered_model: vk-kernel, alias: champion}
