# The mismatch study's layouts (same seed and families as mismatch.yaml) with the closed-loop backup:
# the stored and abort plans are tracked by LQR feedback instead of replayed open loop.
name: mismatch-feedback
seed: 0
families:
  - {family: paper-like, count: 30}
  - {family: clutter, count: 30}
  - {family: ceiling, count: 30}
variants:
  - {name: kernel-mismatch-feedback, terminal: kernel, abort: true, plant: mismatch, mpc: paper-feedback}
  - {name: none-mismatch-feedback, terminal: none, abort: true, plant: mismatch, mpc: paper-feedback}
mpc: paper
model: null
duration: 5.0
