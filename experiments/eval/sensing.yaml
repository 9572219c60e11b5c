# Sensing range (issue 17): only obstacles that meet the cube p +- R around the vehicle are known to the box and
# the route planner, accumulated as a map while it flies.  The rule: the box's initial half-width is at most the
# smallest R (box.half_width: 1.0 here for every cell, so only the knowledge differs between cells); a config with
# R < box.half_width is refused.  20 layouts x kernel / none x R in {1, 1.5, 2} x N = 25: 120 episodes.
# vk evaluate --config sensing
name: sensing
seed: 3
families:
  - {family: paper-like, count: 5}
  - {family: clutter, count: 5}
  - {family: gap, count: 5}
  - {family: ceiling, count: 5}
variants:
  - {name: kernel, terminal: kernel, abort: true}
  - {name: none, terminal: none, abort: true}
horizons: [25]
sensing_ranges: [1.0, 1.5, 2.0]
box: {half_width: 1.0}
mpc: paper
model: null
duration: 5.0
