# A robustness study: the true vehicle is 10 % heavier, its inertia 15 % larger, its rotors 5 % weaker,
# and every input carries 1 % (of u_max) Gaussian noise.
name: mismatch
dt: 1.0e-4
mass_scale: 1.10
inertia_scale: 1.15
thrust_scale: 0.95
input_noise: 0.01
seed: 0
