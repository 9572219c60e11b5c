# A small VBOC dataset: minutes on 2 cores. Problems per paper Sec. III.
name: quick
seed: 0
problems: 2000
shard_size: 100
root: data/vboc
platform: alpha-ted6r
ocp:
  horizon: 25      # M steps of dt: 1.0 s to come to rest (gamma has converged: `vk vboc horizon-check`)
  dt: 0.04         # 2 x the MPC's Ts = 20 ms, integrated by 2 RK4 substeps of 20 ms
  substeps: 2
  retries: 2
sampling:
  b_max: 2.0       # box faces lo in [-b_max, -r], hi in [r, b_max]
