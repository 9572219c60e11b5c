# The robust scheme (issue 22): the paper's controller for a vehicle that is not its model.
# Three layers on top of the paper: (1) constraint tightening (tube MPC): the box and the inputs keep a margin
# that grows along the horizon to a declared bound on the tracking error, the kernel is certified in the box
# shrunk by that bound and the abort keeps it; (2) LQR feedback tracking of the stored and abort plans;
# (3) the strict abort: re-planned from the vehicle's actual state when it is off the plan's start.
# The bound is a measurement (README "Safe under model error"): the mismatch set's largest tracking error.
name: robust
horizon: 60
ts: 0.02
q: [100, 100, 100, 100, 100, 100, 10, 10, 10, 50, 50, 50]
r: 1.0
input_reference: zero
box_margin: 0.01
terminal:
  kind: kernel
  alpha: 0.22             # the kernel for the uncertain model: 1 - 0.95 x min kappa, kappa = VBOC label of the
                          # worst mismatch vertex / nominal label (0.818 over 150 problems: vk kernel uncertain)
  model: null
solver:
  iterations: 1
  init_iterations: 30
  qp_max_iter: 30
  hpipm_mode: speed_abs
feasibility:
  position_tol: 0.0
  attitude_tol: 0.01
  terminal_tol: 0.02
abort:
  enabled: true
  backup: feedback
  horizon: 50
  replan: deviation
  replan_tol: 0.005
tube:
  position_error: 0.05    # m: the tracking-error bound the box keeps (measured: see the README)
  input_reserve: 0.08     # of u_max: room for the feedback (the mismatched vehicle needs 16 % more hover thrust)
  time_constant: 0.2      # s: how fast the bound is reached after a solve
