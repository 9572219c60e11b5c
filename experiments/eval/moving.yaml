# Moving obstacles (issue 26): the `moving` family (obstacles crossing the straight line from start to goal at
# constant velocities, timed to cross it about where a vehicle cruising at 2 m/s would be) at three obstacle
# speeds (the obstacle_speeds axis: every moving obstacle at 0.5, 1 and 2 m/s, keeping where and when it crosses
# the line; cells <variant>@o<speed>).  kernel / equilibrium / none (terminal constraint; abort on, the mission
# resumes from rest after an abort, as in claims.yaml), route guidance, the box among the obstacles' sweep over
# the window (docs/moving.md); and the paper's controller blind to motion (mpc: paper-snapshot, the box among
# the obstacles where they are now) with the kernel and with none, the baseline that shows what the sweep buys.
# 50 layouts x 5 variants x 3 obstacle speeds = 750 episodes (about 10 min on 2 cores).
# vk evaluate --config moving --no-mlflow
name: moving
seed: 26
families:
  - {family: moving, count: 50}
variants:
  - {name: kernel, terminal: kernel, abort: true, resume: true}
  - {name: equilibrium, terminal: equilibrium, abort: true, resume: true}
  - {name: none, terminal: none, abort: true, resume: true}
  - {name: kernel-snapshot, terminal: kernel, abort: true, resume: true, mpc: paper-snapshot}
  - {name: none-snapshot, terminal: none, abort: true, resume: true, mpc: paper-snapshot}
obstacle_speeds: [0.5, 1, 2]
mpc: paper
model: null
duration: 8.0
success: {position: 0.2, speed: 0.5}
stop_settled: 1.0
