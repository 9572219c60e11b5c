# A smoke test of moving obstacles end to end (the moving family, the obstacle_speeds axis, the report's
# snapshots and animation; tests/service/test_moving_eval.py): 1 layout x kernel / none (the paper's reference,
# no route guidance, so the 0.8 s budget is not grown) x 2 obstacle speeds = 4 short episodes.
# vk evaluate --config moving-quick --no-mlflow
name: moving-quick
seed: 26
families:
  - {family: moving, count: 1}
variants:
  - {name: kernel, terminal: kernel, abort: true, resume: true, guidance: none}
  - {name: none, terminal: none, abort: true, guidance: none}
obstacle_speeds: [1, 2]
mpc: paper
model: null
duration: 0.8
success: {position: 0.2, speed: 0.5}
