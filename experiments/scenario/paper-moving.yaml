# A moving version of the paper's flight (issue 26, docs/moving.md): the three obstacles of Table I, static, and a
# fourth, a 0.5 m cube crossing the flight's upper part at 1 m/s along -y (it passes x = 3.5, z = 4 at y = 0 at t = 3 s).
# The scene of `vk bench mpc --scenario paper-moving` (the step time among movers against `--scenario paper`).
name: paper-moving
platform: alpha-ted6r
start: [0.0, 0.0, 0.0]
target: [2.0, 0.0, 5.0, 0.0, 0.0, 0.0]   # position (m), ZYX Euler angles (rad)
duration: 5.0
obstacles:                                # centre and full side lengths, m (Table I); velocity, m/s
  - {center: [2.0, 0.0, 0.5], size: [0.5, 2.0, 2.0]}
  - {center: [-1.5, 0.0, 1.0], size: [0.5, 3.0, 3.0]}
  - {center: [0.0, 0.0, 3.0], size: [2.0, 2.0, 0.5]}
  - {center: [3.5, 3.0, 4.0], size: [0.5, 0.5, 0.5], velocity: [0.0, -1.0, 0.0]}
box:
  half_width: 2.0       # initial box p0 +- 2 m
  method: robust
