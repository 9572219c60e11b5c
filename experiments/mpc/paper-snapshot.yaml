# The paper's controller blind to motion (issue 26, docs/moving.md): among moving obstacles its box is computed
# among the obstacles where they are now, as if they were static (mpc.moving.predict: current); no guarantee.
# The baseline that shows what the swept sets buy (experiments/eval/moving.yaml).
name: paper-snapshot
horizon: 60
ts: 0.02
q: [100, 100, 100, 100, 100, 100, 10, 10, 10, 50, 50, 50]
r: 1.0
input_reference: zero     # ||u||_R^2 on u / u_max, as in the paper
box_margin: 0.01          # m: the solver keeps positions this far inside the box eroded by r
terminal:
  kind: kernel            # kernel | equilibrium | none
  alpha: 0.05
  model: null             # null: the shipped kernel; or a folder, runs:/..., models:/vk-kernel@champion
solver:
  iterations: 1           # real-time iteration
  init_iterations: 30
  qp_max_iter: 30
  hpipm_mode: speed_abs
feasibility:
  position_tol: 0.0       # m beyond the box eroded by r (the solver keeps box_margin inside it)
  attitude_tol: 0.01      # rad
  terminal_tol: 0.02      # m/s
abort:
  enabled: true
  horizon: 50             # M = 50 steps of 20 ms: 1 s to come to rest
moving:
  predict: current        # the snapshot: the obstacles where they are now, as if static
