# A fresh test set for the paper's kernel (issue 25's targets): VBOC problems no kernel was trained on
# (seed 2512, never a training seed), a third moved next to a wall (clearance min_j |b_j| - r < 0.1 m,
# d turned into that wall).  The gate of experiments/train/fatrop.yaml certifies on it:
#   vk kernel certify MODEL --dataset paper-test --out data/certify/MODEL-paper-test
name: paper-test
seed: 2512
problems: 6000
shard_size: 250
root: data/vboc
platform: alpha-ted6r
ocp: {horizon: 25, dt: 0.04, substeps: 2, retries: 2}
sampling: {b_max: 2.0, near_wall_share: 0.33, near_wall_gap: 0.1}
