# The paper's two claims on the same layouts: safe where no terminal constraint is (none collides once the
# vehicle is asked to fly fast), and less conservative than the equilibrium set (the kernel reaches the goal
# sooner).  Route guidance; every variant at every horizon N and requested cruise speed v (the reference moves
# along the route at v and carries v as its velocity).  The lab's RC-MPC baseline matrix: none (naive),
# equilibrium (zero velocity), soft (the kernel as a penalty), kernel (hard terminal + abort: the paper),
# receding (the receding constraint).  Aborts resume the mission from rest; kernel-noresume is the paper's
# abort that ends the flight.  50 layouts x 6 variants x 3 N x 4 speeds = 3600 episodes.
# The episode budget is at least 8 s (the route budget, route length / v + 2 s, is shorter than the flight at
# v >= 2 m/s on most layouts: a 5 s floor made slower variants time out while still approaching the goal).
# vk evaluate --config claims --no-mlflow
name: claims
seed: 21
families:
  - {family: paper-like, count: 13}
  - {family: clutter, count: 13}
  - {family: gap, count: 12}
  - {family: ceiling, count: 12}
variants:
  - {name: kernel, terminal: kernel, abort: true, resume: true}
  - {name: kernel-noresume, terminal: kernel, abort: true, resume: false}
  - {name: equilibrium, terminal: equilibrium, abort: true, resume: true}
  - {name: none, terminal: none, abort: true, resume: true}
  - {name: soft, terminal: soft, abort: true, resume: true}
  - {name: receding, terminal: receding, abort: true, resume: true}
horizons: [15, 25, 60]
speeds: [1, 2, 4, 6]
mpc: paper
model: null
duration: 8.0
success: {position: 0.2, speed: 0.5}
oracle: true
stop_settled: 1.0
