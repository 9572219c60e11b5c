# The horizon study (issue 17): where the learned kernel matters.  The default families, 13 layouts each
# (52), x kernel / equilibrium / none (abort on, route guidance) x N in {15, 25, 40, 60}: 624 episodes,
# >= 50 per (variant, N) cell, on the same layouts.  vk evaluate --config horizons  (or jobs/evaluate.py).
name: horizons
seed: 1
families:
  - {family: paper-like, count: 13}
  - {family: clutter, count: 13}
  - {family: gap, count: 13}
  - {family: ceiling, count: 13}
variants:
  - {name: kernel, terminal: kernel, abort: true}
  - {name: equilibrium, terminal: equilibrium, abort: true}
  - {name: none, terminal: none, abort: true}
horizons: [15, 25, 40, 60]
mpc: paper
model: null
duration: 5.0
success: {position: 0.2, speed: 0.5}
