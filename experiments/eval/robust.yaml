# The robust scheme measured (issue 22): the mismatch study's 90 layouts (same seed and families as
# mismatch.yaml) at N = 60 and 25. On the mismatch plant (10 % heavier, 15 % more inertia, 5 % weaker
# rotors, 1 % input noise): the robust preset (tube + feedback + strict abort) beside the paper's kernel,
# the paper's kernel with feedback tracking only, equilibrium and none; on the nominal plant: the robust
# preset and the paper's kernel (the cost of robustness where the model is right).
name: robust
seed: 0
families:
  - {family: paper-like, count: 30}
  - {family: clutter, count: 30}
  - {family: ceiling, count: 30}
variants:
  - {name: robust-mismatch, terminal: kernel, abort: true, plant: mismatch, mpc: robust}
  - {name: kernel-mismatch, terminal: kernel, abort: true, plant: mismatch}
  - {name: feedback-mismatch, terminal: kernel, abort: true, plant: mismatch, mpc: paper-feedback}
  - {name: equilibrium-mismatch, terminal: equilibrium, abort: true, plant: mismatch}
  - {name: none-mismatch, terminal: none, abort: true, plant: mismatch}
  - {name: robust-nominal, terminal: kernel, abort: true, plant: nominal, mpc: robust}
  - {name: kernel-nominal, terminal: kernel, abort: true, plant: nominal}
mpc: paper
model: null
duration: 5.0
horizons: [60, 25]
