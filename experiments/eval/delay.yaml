# Actuator delay (issue 22): the mismatch sweep's 30 layouts (same seed and families) on plants whose actuators
# apply each command 1 or 2 samples (20 / 40 ms) late. The robust preset unaware of the delay, beside the same
# with the delay declared (mpc.input_delay: the controller plans from the state predicted that far ahead,
# vk.control.delay), and the paper's kernel with the delay declared.
name: delay
seed: 0
families:
  - {family: paper-like, count: 10}
  - {family: clutter, count: 10}
  - {family: ceiling, count: 10}
variants:
  - {name: robust-blind-d1, terminal: kernel, abort: true, mpc: robust, plant: input_delay=1}
  - {name: robust-aware-d1, terminal: kernel, abort: true, mpc: robust, plant: input_delay=1, input_delay: 1}
  - {name: robust-blind-d2, terminal: kernel, abort: true, mpc: robust, plant: input_delay=2}
  - {name: robust-aware-d2, terminal: kernel, abort: true, mpc: robust, plant: input_delay=2, input_delay: 2}
  - {name: kernel-aware-d2, terminal: kernel, abort: true, mpc: paper, plant: input_delay=2, input_delay: 2}
  - {name: robust-aware-mismatch-d2, terminal: kernel, abort: true, mpc: robust, plant: mismatch+input_delay=2, input_delay: 2}
mpc: paper
model: null
duration: 5.0
