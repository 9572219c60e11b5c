# A robustness study: the same kind of layouts, the vehicle 10 % heavier with 15 % more inertia, 5 % weaker
# rotors and 1 % input noise (experiments/plant/mismatch.yaml) than the controller's model.
name: mismatch
seed: 0
families:
  - {family: paper-like, count: 30}
  - {family: clutter, count: 30}
  - {family: ceiling, count: 30}
variants:
  - {name: kernel-mismatch, terminal: kernel, abort: true, plant: mismatch}
  - {name: equilibrium-mismatch, terminal: equilibrium, abort: true, plant: mismatch}
  - {name: none-mismatch, terminal: none, abort: true, plant: mismatch}
mpc: paper
model: null
duration: 5.0
