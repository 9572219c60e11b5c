# The claims preset's layouts flown hard: the cost's position weights x10 (position_weight: 10) at the two
# fastest requested speeds, kernel / equilibrium / none (aborts resume), N in {15, 25}: where the vehicle is
# pulled toward the faces fast enough for a plan without a viable terminal state to run out of room.
# 50 layouts x 3 variants x 2 N x 2 speeds = 600 episodes.  vk evaluate --config claims-aggressive --no-mlflow
name: claims-aggressive
seed: 21
families:
  - {family: paper-like, count: 13}
  - {family: clutter, count: 13}
  - {family: gap, count: 12}
  - {family: ceiling, count: 12}
variants:
  - {name: kernel, terminal: kernel, abort: true, resume: true, position_weight: 10.0}
  - {name: equilibrium, terminal: equilibrium, abort: true, resume: true, position_weight: 10.0}
  - {name: none, terminal: none, abort: true, resume: true, position_weight: 10.0}
horizons: [15, 25]
speeds: [4, 6]
mpc: paper
model: null
duration: 8.0
success: {position: 0.2, speed: 0.5}
stop_settled: 1.0
