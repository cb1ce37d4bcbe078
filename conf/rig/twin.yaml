# Digital twin: the plant plus what a real rig adds.
kind: twin
rate_hz: 100.0
safety:
  angle_limit: 0.8         # rad
  max_late_ticks: 5
  i_max: 3.0               # A, clamp at the output
twin:
  seed: 11
  truth:                    # hidden from identification
    k1: 12.9
    k2: 6.6
    b1: 0.085
    b2: 0.125
    b_w1: 1.2e-4
    b_w2: 0.9e-4
    theta1_0: 0.01
    theta2_0: -0.015
  encoder_ppr: 2048
  gyro_noise: 0.01          # rad/s rms
  gyro_bias: [0.02, -0.015] # rad/s
  adc_bits: 16
  adc_range: 10.0           # V
  delay_steps: 1
  weight_mass: 0.05         # kg per weight
sysid:
  displacement: 0.15        # rad, initial displacement of the free responses
  duration: 6.0             # s per record
  pulse_current: 1.0        # A
  pulse_time: 0.5           # s
  spindown_time: 20.0       # s
trials:
  masses_g: [0, 100, 200, 300]
  n_positions: 10
  policies: [fnn_nominal, lstm_robust]
  duration: 4.0
  theta_max: 0.3            # rad, initial positions
  seed: 5
