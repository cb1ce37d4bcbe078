plant:
  source: identified
  params:
    m_p: 1.49
    l_p: 0.31
    I_p:
    - - 0.19
      - 0.0
      - 0.0
    - - 0.0
      - 0.19
      - 0.0
    - - 0.0
      - 0.0
      - 0.01
    k1: 12.5
    k2: 6.9
    theta1_0: 0.0
    theta2_0: 0.0
    b1: 0.09
    b2: 0.12
    b_w1: 0.000111
    b_w2: 9.4e-05
    K: 0.13
    I_w: 0.000753
    I_wt: 0.000395
    I_rotor: 1.81e-05
    alpha: 1.5707963267948966
    g: 9.81
  mass_holder_height: 0.31
  i_max: 3.0
  wheel_speed_max: 300.0
ocp:
  horizon: 4.0
  dt: 0.01
  rk4_substeps: 1
  terminal: lqr
  Q:
  - 50000.0
  - 50000.0
  - 500.0
  - 100.0
  - 0.01
  - 0.01
  R:
  - 1.0e-05
  - 1.0e-05
  expert_Q:
  - 1000000.0
  - 1000000.0
  - 10000.0
  - 2000.0
  - 0.01
  - 0.01
  u_max: 3.0
  phidot_max: 300.0
  solver: ipopt_gn
  tol: 1.0e-06
  max_iter: 500
  max_cpu_time: 120.0
  compile: true
  guess: lqr
  fallback: exact
  window_box: true
  window_tighten: 0.98
sampling:
  seed: 20240601
  theta_max: 0.7853981633974483
  thetadot_max: 5.0
  phidot_max: 300.0
  perturbation:
    mass_frac:
    - 0.0
    - 0.3
    spring_scale:
    - 0.8
    - 1.0
    friction_scale:
    - 0.8
    - 1.2
  sets:
    nominal:
      n: 8000
      perturbed: false
    perturbed:
      n: 15000
      perturbed: true
  shard_size: 100
filter:
  require_converged: true
  max_constraint_violation: 0.0001
  final:
    window: 0.5
    theta_max: 0.035
    thetadot_max: 0.1
  cost_outlier_mad: 10.0
  test_size: 500
  seed: 7
model:
  fnn:
    hidden:
    - 128
    - 128
    - 128
    activation: relu
    window: 1
    with_currents: false
  rnn:
    hidden: 128
    layers: 2
    head:
    - 128
    - 128
    dropout: 0.0
    window: 10
    with_currents: false
    mode: stateful
    chunk: 100
  lstm:
    hidden: 128
    layers: 2
    head:
    - 128
    - 128
    dropout: 0.25
    window: 10
    with_currents: false
    mode: stateful
    chunk: 100
train:
  optimizer: rmsprop
  lr: 0.0008
  epochs: 100
  batch_size: 2048
  val_fraction: 0.1
  seed: 0
  device: auto
  num_threads: 1
  drop_final: 0.0
  select:
    by: closed_loop
    every: 1
    n_traj: 0
    patience: 25
  aggregate:
    rounds: 1
    rollouts: 200
    candidates: null
    label_every: 20
    epochs: 6
    weight: 1.0
    shard_size: 25
    seed: 7
    plants:
      mass_frac:
      - 0.0
      - 0.45
      spring_scale:
      - 0.7
      - 1.0
      friction_scale:
      - 0.8
      - 1.2
      rest_offset:
      - 0.0
      - 0.0
      sensor_noise: 0.0
      delay_steps: 0
  parallel_jobs: 2
  jobs:
    fnn_nominal:
      arch: fnn
      nominal: 4800
      perturbed: 0
      aggregate: false
      max_epochs: null
    rnn_nominal:
      arch: rnn
      nominal: 4800
      perturbed: 0
      aggregate: false
      max_epochs: null
    fnn_robust:
      arch: fnn
      nominal: 2000
      perturbed: 7000
      aggregate: false
      max_epochs: null
    lstm_robust:
      arch: lstm
      nominal: 2000
      perturbed: 7000
      aggregate: true
      max_epochs: 12
evaluate:
  policies:
  - free
  - lqr
  - lqr_true
  - ocp_replay
  - mpc
  - fnn_nominal
  - rnn_nominal
  - fnn_robust
  - lstm_robust
  extra_policies: []
  sets:
  - nominal
  - perturbed
  n_test: 500
  table_n: 100
  success:
    window: 0.5
    theta_max: 0.035
    thetadot_max: 0.1
    blowup: 100.0
  mpc:
    n_traj: 20
    horizon: 1.0
    recompute_every: 1
    max_cpu_time: 2.0
  roles:
    nominal_nn: fnn_nominal
    rnn_nn: rnn_nominal
    robust_nn: lstm_robust
  response_traj: 0
  backend: onnx
  torch_threads: 1
robustness:
  seed: 20261215
  random:
    n: 500
    sets:
    - nominal
    - perturbed
    perturbation: null
  map:
    n: 200
    mass_frac:
    - 0.0
    - 0.1
    - 0.2
    - 0.3
    - 0.45
    - 0.6
    spring_scale:
    - 1.0
    - 0.9
    - 0.8
    - 0.7
    - 0.6
    friction_scale:
    - 1.0
    rest_offset:
    - 0.0
  ceiling:
    random_n: 500
    map_n: 20
    tighten: 0.98
    max_cpu_time: 4.0
    shard_size: 50
  mpc:
    random_n: 10
  compare:
  - - robust_nn
    - nominal_nn
  - - nominal_nn
    - lqr
  - - robust_nn
    - lqr
  - - nominal_nn
    - lqr_true
  - - robust_nn
    - lqr_true
rig:
  kind: twin
  period: 0.01
  safety:
    angle_limit: 0.8
    max_late_ticks: 5
    watchdog_periods: 3
    i_max: 3.0
  sensors:
    encoder_ppr: 2048
    gyro_v_per_rad_s: 0.063
    gyro_zero_v:
    - 1.5
    - 1.5
    ai_range: 5.0
    ao_v_per_a: 2.0
    ao_offset_v: 0.0
    ao_range: 10.0
    wheel_speed_tau: 0.02
    gyro_zero_samples: 50
  twin:
    seed: 11
    truth:
      k1: 12.9
      k2: 6.6
      b1: 0.085
      b2: 0.125
      b_w1: 0.00012
      b_w2: 9.0e-05
      theta1_0: 0.004
      theta2_0: -0.007
    gyro_noise: 0.01
    gyro_bias:
    - 0.02
    - -0.015
    adc_bits: 16
    delay_steps: 1
    substeps: 2
    weight_mass: 0.05
    weight_radius: 0.015
    weight_thickness: 0.009
  sysid:
    displacement: 0.15
    duration: 6.0
    pulse_current: 1.0
    pulse_time: 0.5
    spindown_time: 20.0
    spindown_min_speed: 2.0
  trials:
    masses_g:
    - 0
    - 100
    - 200
    - 300
    n_positions: 10
    policies:
    - fnn_nominal
    - fnn_robust
    - lstm_robust
    duration: 4.0
    theta_max: 0.3
    seed: 5
  daq: null
  operator: false
tracking:
  enabled: true
  uri: sqlite:///mlflow.db
  artifact_location: mlruns
  experiment: rwip
parallel:
  scheduler: null
  n_workers: null
  threads_per_worker: 1
shards:
  overwrite: false
scale_name: thesis
key: null
