# @package _global_
# Minutes on two cores: smoke runs and the integration test. Counts and epochs only.
scale_name: quick
sampling:
  sets:
    nominal: {n: 80}
    perturbed: {n: 120}
  shard_size: 20
filter:
  test_size: 20
train:
  epochs: 3
  aggregate: {rounds: 1, rollouts: 10, epochs: 2, shard_size: 5}
  jobs:
    fnn_nominal: {nominal: 40}
    rnn_nominal: {nominal: 40}
    fnn_robust: {nominal: 20, perturbed: 60}
    lstm_robust: {nominal: 20, perturbed: 60}
evaluate:
  n_test: 20
  table_n: 20
  mpc: {n_traj: 2}
robustness:
  random: {n: 20}
  map: {n: 10}
  ceiling: {random_n: 10, map_n: 2, max_cpu_time: 2.0, shard_size: 10}
  mpc: {random_n: 1}
rig:
  sysid: {duration: 3.0, spindown_time: 8.0}
  trials: {n_positions: 2}
