# The abort backup decision (issue 17): the paper's open-loop replay of the stored and abort plans vs the
# LQR-tracked backup (abort.backup: feedback, experiments/mpc/paper-feedback.yaml), kernel variant, on the nominal
# plant and on the mismatched one (experiments/plant/mismatch.yaml), at N = 15 and 60.  The mismatch preset's
# families and seed, 6 layouts each: 18 layouts x 4 variants x 2 N = 144 episodes.  Without route guidance (the
# paper's scheme, as the mismatch study was first measured): no wall-clock planner in the loop, so the outcome does
# not depend on the machine's load, and the vehicle parks at box faces, where the backup is needed most.
# vk evaluate --config backup
name: backup
seed: 0
families:
  - {family: paper-like, count: 6}
  - {family: clutter, count: 6}
  - {family: ceiling, count: 6}
variants:
  - {name: open-loop, terminal: kernel, abort: true, guidance: none}
  - {name: feedback, terminal: kernel, abort: true, guidance: none, mpc: paper-feedback}
  - {name: open-loop-mismatch, terminal: kernel, abort: true, guidance: none, plant: mismatch}
  - {name: feedback-mismatch, terminal: kernel, abort: true, guidance: none, plant: mismatch,
     mpc: paper-feedback}
horizons: [15, 60]
mpc: paper
model: null
duration: 5.0
