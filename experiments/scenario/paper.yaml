# The paper's flight (Sec. V): start at rest at the origin, reach xi_r = [2, 0, 5, 0, 0, 0] in 5 s.
name: paper
platform: alpha-ted6r
start: [0.0, 0.0, 0.0]
target: [2.0, 0.0, 5.0, 0.0, 0.0, 0.0]   # position (m), ZYX Euler angles (rad)
duration: 5.0
obstacles:                                # centre and full side lengths, m (Table I)
  - {center: [2.0, 0.0, 0.5], size: [0.5, 2.0, 2.0]}
  - {center: [-1.5, 0.0, 1.0], size: [0.5, 3.0, 3.0]}
  - {center: [0.0, 0.0, 3.0], size: [2.0, 2.0, 0.5]}
box:
  half_width: 2.0       # initial box p0 +- 2 m
  method: robust        # or: paper (Sec. IV-A as written)
# success: {position: 0.2, speed: 0.5}   # the default (vk.config.SuccessConfig, as in evaluations): "reached the
#                                        # target" = final error <= 0.2 m and twist norm <= 0.5 (m/s, rad/s)
