# Issue 25's second training dataset: the paper's OCP, fatrop, 150,000 problems from seed 7 (not the seeds
# of fatrop60k, paper-test or paper-probe), 30 % of them next to a wall (the fresh test set has 33 %; the
# fatrop60k dataset none), for the data-size row of docs/kernel.md's rounds table.
name: fatrop150k-nw
seed: 7
problems: 150000
shard_size: 1000
root: data/vboc
platform: alpha-ted6r
ocp: {horizon: 25, dt: 0.04, substeps: 2, retries: 2}
sampling: {b_max: 2.0, near_wall_share: 0.3, near_wall_gap: 0.1}
