# The default sweep: 200 layouts (50 per family) x 3 variants (kernel / equilibrium / none, abort on) = 600 episodes.
name: default
seed: 0
families:
  - {family: paper-like, count: 50}
  - {family: clutter, count: 50}
  - {family: gap, count: 50}
  - {family: ceiling, count: 50}
variants:
  - {name: kernel, terminal: kernel, abort: true}
  - {name: equilibrium, terminal: equilibrium, abort: true}
  - {name: none, terminal: none, abort: true}
mpc: paper
model: null
duration: 5.0
success: {position: 0.2, speed: 0.5}
