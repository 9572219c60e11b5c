# Issue 25's round 2: round 1's kernel (models:/vk-kernel/4, the shipped kernel) certified on the closed-loop
# states of the claims preset, whose directions are mostly linear (rare in the training data): its false-safe
# problems there, problems near them and near walls, added to round 1's data.  In a clean clone with the store
# of rounds 0 and 1:
#   vk evaluate --config claims --set 'variants=[{name: kernel, terminal: kernel, abort: true, resume: true}]' \
#       --horizons 15,25,60 --model shipped --no-mlflow --out data/eval/claims-v4
#   vk kernel certify models:/vk-kernel/4 --episodes data/eval/claims-v4 --vboc fatrop --problems 400 \
#       --out data/certify/claims-V4
#   vk generate --config fatrop --from-certify data/certify/claims-V4 --boundary 8000 --near-walls 2000 \
#       --model models:/vk-kernel/4                  # data/vboc/fatrop60k-cex-979282cac095, 10,562 problems
# then: vk train --config fatrop-cex2 (one trial, round 1's champion recipe, two threads)
name: fatrop-cex2
dataset: [fatrop, fatrop-nw, data/vboc/fatrop60k-cex-c0ba7d5be2e1, data/vboc/fatrop60k-cex-979282cac095]
split: {val: 0.1, test: 0.1, seed: 0}
model: {width: 512, depth: 2, activation: gelu, output: exp, features: physics-frames}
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
  - {name: frames-w16}
threads_per_trial: 2
slice_points: 41
selection: {alpha: 0.05, max_overestimation: 0.01}
gate:                              # issue 25's targets
  alpha: 0.05
  max_heldout_overestimation: 0.01
  max_falsesafe: 0.01
  max_median_rel_error: 0.03
  certify: paper-test
mlflow: {experiment: vk-kernel, registered_model: vk-kernel, alias: champion}
