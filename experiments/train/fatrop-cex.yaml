# Issue 25's round 1 and the kernel it ships: the fatrop data (fatrop60k + fatrop150k-nw, 30 % of the new problems
# near a wall) plus one counterexample dataset of round 0's model (models:/vk-kernel/3, the same recipe on the
# same base: experiments/train/fatrop.yaml with dataset=[fatrop, fatrop-nw]), and a trial on the physics-frames
# features beside the physics ones.  The counterexamples, in a clean clone with round 0's registry:
#   vk kernel certify models:/vk-kernel/3 --dataset paper-probe --problems 3000 --out data/certify/probe-V3
#   vk generate --config fatrop --from-certify data/certify/probe-V3 --boundary 6000 --near-walls 6000 \
#       --model models:/vk-kernel/3                  # data/vboc/fatrop60k-cex-c0ba7d5be2e1, 12,150 problems
# then: vk train --config fatrop-cex
name: fatrop-cex
dataset: [fatrop, fatrop-nw, data/vboc/fatrop60k-cex-c0ba7d5be2e1]
split: {val: 0.1, test: 0.1, seed: 0}
model: {width: 512, depth: 2, activation: gelu, output: exp, features: physics}
optim:
  epochs: 150
  batch_size: 1024
  lr: 1.0e-3
  lr_schedule: cosine
  weight_decay: 1.0e-5
  loss: log
  overestimate_weight: 16.0
  calibrate: 0.008
  calibrate_alpha: 0.05
trials:
  - {name: physics-w16}
  - {name: frames-w16, model: {features: physics-frames}}
threads_per_trial: 1
slice_points: 41
selection: {alpha: 0.05, max_overestimation: 0.01}
gate:                              # issue 25's targets
  alpha: 0.05
  max_heldout_overestimation: 0.01 # test split, (1 - 0.05) phi > gamma
  max_falsesafe: 0.01              # fresh test set (paper-test), (1 - 0.05) phi > gamma*
  max_median_rel_error: 0.03       # fresh test set, |phi - gamma*| / gamma*
  certify: paper-test
mlflow: {experiment: vk-kernel, registered_model: vk-kernel, alias: champion}
