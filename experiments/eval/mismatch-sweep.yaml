# The mismatch sweep (issue 22): how far the simulated vehicle may stray from the controller's model before a
# controller collides. The mismatch study's families (mismatch.yaml, same seed) with 10 layouts each, the
# robust MPC (experiments/mpc/robust.yaml) and the paper's kernel MPC, each flown at every plant below on the
# same layouts. Each plant changes one axis alone
# against the nominal vehicle (inline specs <field>=<value>, vk.config.load.plant_from_spec): mass, inertia,
# rotor thrust coefficient (scales), input delay (samples of 20 ms), a constant wind along x (N, world frame),
# input noise (std, fraction of u_max); plus nominal and the combined mismatch preset. The report's mismatch
# sweep section gives, per variant and axis, the largest level with 0 collisions at it and every level nearer
# nominal. 30 layouts x 2 variants x 20 plants = 1200 episodes.
name: mismatch-sweep
seed: 0
families:
  - {family: paper-like, count: 10}
  - {family: clutter, count: 10}
  - {family: ceiling, count: 10}
variants:
  - {name: robust, terminal: kernel, abort: true, mpc: robust}
  - {name: kernel, terminal: kernel, abort: true, mpc: paper}
plants:
  - nominal
  - mismatch
  - mass_scale=1.05
  - mass_scale=1.1
  - mass_scale=1.2
  - mass_scale=1.3
  - inertia_scale=1.15
  - inertia_scale=1.3
  - inertia_scale=1.5
  - thrust_scale=0.95
  - thrust_scale=0.9
  - thrust_scale=0.85
  - input_delay=1
  - input_delay=2
  - wind_x=1
  - wind_x=2
  - wind_x=4
  - input_noise=0.01
  - input_noise=0.02
  - input_noise=0.05
mpc: paper
model: null
duration: 5.0
