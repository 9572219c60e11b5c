# The default sweep: 200 layouts (50 per family) x 4 variants = 800 episodes.  kernel / equilibrium / none
# (terminal constraint; abort on) fly with route guidance (the default, vk.control.guidance); kernel-none is
# the paper's scheme (guidance none: the reference is the goal), reported beside kernel.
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
  - {name: kernel-none, terminal: kernel, abort: true, guidance: none}
mpc: paper
model: null
duration: 5.0
success: {position: 0.2, speed: 0.5}
