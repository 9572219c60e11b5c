# Issue 25's kernel: the paper's sweep (experiments/train/paper.yaml) on the fatrop dataset plus
# counterexample datasets, gated by the issue's targets on a fresh test set (experiments/vboc/paper-test.yaml).
# Round 0: vk train --config fatrop                          (dataset: fatrop60k alone; the gate decides @champion)
# Round k: vk kernel certify models:/vk-kernel/<v> --dataset paper-probe --out data/certify/probe-<v>
#          vk generate --config fatrop --from-certify data/certify/probe-<v> --boundary 2000 --near-walls 2000
#          vk train --config fatrop --set 'dataset=[fatrop, data/vboc/fatrop60k-cex-<hash>]'
name: fatrop
dataset: fatrop                # experiments/vboc/fatrop.yaml: the dataset fatrop60k-a91127764b70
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
  - {name: physics-w32, optim: {overestimate_weight: 32.0}}
threads_per_trial: 1
slice_points: 41
selection: {alpha: 0.05, max_overestimation: 0.01}
gate:                              # issue 25's targets
  alpha: 0.05
  max_heldout_overestimation: 0.01 # test split, (1 - 0.05) phi > gamma
  max_falsesafe: 0.01              # fresh test set (paper-test), (1 - 0.05) phi > gamma*
  max_median_rel_error: 0.03       # fresh test set, |phi - gamma*| / gamma*
  certify: paper-test
loop: {rounds: 1, probe: paper-probe, boundary: 2000, near_walls: 2000}
mlflow: {experiment: vk-kernel, registered_model: vk-kernel, alias: champion}
