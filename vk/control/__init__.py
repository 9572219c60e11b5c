"""The safe MPC (paper Sec. IV): the OCP, its terminal set, the real-time solver, the safe abort.

    min sum_k ||x_k - x_r||_Q^2 + ||u_k||_R^2 + ||x_N - x_r||_P^2
    s.t. x_{k+1} = f(x_k, u_k),  p_k in B*,  0 <= u_k <= u_max,  x_N in X_N          (eq. 8)
    X_N = { x | phi(eta, d, b*) >= ||nu|| }                                           (eq. 9)

:mod:`.ocp` (the problem as data, IPOPT reference), :mod:`.terminal` (X_N: kernel, rest, none),
:mod:`.sqp` (Gauss-Newton SQP over compiled stages and HPIPM), :mod:`.mpc` (one MPC step),
:mod:`.abort` (the safe-abort supervisor, Sec. IV-B).
"""
