# The simulated vehicle equals the model: RK4 at 0.1 ms, input held over each 20 ms sample.
name: nominal
dt: 1.0e-4
