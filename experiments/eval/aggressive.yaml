# Aggressiveness (issue 17): the paper's scheme (no route guidance: the goal is the MPC's reference) with the
# cost's position weights as given (x1) and 10x larger (position_weight: 10, the vehicle is pulled harder toward
# the goal: faster, closer to the box faces), kernel vs none, at N = 15 and 25 on the same layouts.
# 16 layouts x 4 variants x 2 N = 128 episodes.  vk evaluate --config aggressive
name: aggressive
seed: 2
families:
  - {family: paper-like, count: 4}
  - {family: clutter, count: 4}
  - {family: gap, count: 4}
  - {family: ceiling, count: 4}
variants:
  - {name: kernel, terminal: kernel, abort: true, guidance: none}
  - {name: kernel-x10, terminal: kernel, abort: true, guidance: none, position_weight: 10.0}
  - {name: none, terminal: none, abort: true, guidance: none}
  - {name: none-x10, terminal: none, abort: true, guidance: none, position_weight: 10.0}
horizons: [15, 25]
mpc: paper
model: null
duration: 5.0
