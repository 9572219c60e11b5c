"""The multirotor model (paper Sec. II): rigid-body dynamics, the platform's allocation, equilibria.

    p_dot = v,  eta_dot = T(eta) omega,  v_dot = -g e3 + R(eta) F u / m,
    omega_dot = J^-1 (-omega x J omega + M u),  0 <= u <= u_max            (eq. 1)

:mod:`.dynamics` (the equations, RK4), :mod:`.hexarotor` (F and M of the alpha-Ted6R and its
physics checks), :mod:`.equilibria` (the hover input, the set S of equilibria).
"""
