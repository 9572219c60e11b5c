# The paper's alpha-Ted6R (Table II) with the authors' code values for c_f, c_t and the tilt.
# Units: kg, kg m^2, m, Hz^2, N/Hz^2, N m/Hz^2, deg, m/s^2.
name: alpha-ted6r
mass: 3.5
inertia: [0.155, 0.147, 0.251]
arm_length: 0.385
propeller_radius: 0.172
safety_radius: 0.557
n_rotors: 6
u_max: 11664.0          # 108^2
thrust_coefficient: 1.5e-3
torque_coefficient: 4.59e-5
tilt_deg: 20.0          # about each arm, alternating sign
gravity: 9.81
attitude_max_deg: 60.0  # |roll|, |pitch| bound in every OCP (our choice)
