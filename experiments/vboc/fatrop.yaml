# The fatrop training dataset of issue 25: the paper's OCP and problems (experiments/vboc/paper.yaml,
# solver fatrop, the default), 60,000 problems from seed 0.  Its folder: data/vboc/fatrop60k-a91127764b70.
name: fatrop60k
seed: 0
problems: 60000
shard_size: 500
root: data/vboc
platform: alpha-ted6r
ocp: {horizon: 25, dt: 0.04, substeps: 2, retries: 2}
sampling: {b_max: 2.0}
