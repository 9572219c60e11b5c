# A smoke test of the evaluation service: 2 layouts per family x 3 variants = 24 episodes (~1 min on 2 cores).
name: quick
seed: 0
families:
  - {family: paper-like, count: 2}
  - {family: clutter, count: 2}
  - {family: gap, count: 2}
  - {family: ceiling, count: 2}
variants:
  - {name: kernel, terminal: kernel, abort: true}
  - {name: equilibrium, terminal: equilibrium, abort: true}
  - {name: none, terminal: none, abort: true}
mpc: paper
model: null        # null: the shipped kernel; or runs:/..., models:/vk-kernel@champion, a folder
duration: 5.0
