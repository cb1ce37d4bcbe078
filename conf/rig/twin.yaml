# The rig. Default: the digital twin (the plant plus what a real rig adds), so the
# pipeline runs without hardware. rig=daq (conf/rig/daq.yaml) runs the same stages on
# the NI-DAQ rig. Validated by rwip.rig.config (docs/rig.md explains every key).
kind: twin
period: ${ocp.dt}           # s, control period: the OCP grid the policies were trained on
safety:
  angle_limit: 0.8          # rad, |theta1| or |theta2| beyond -> zero current and stop
  max_late_ticks: 5         # late sample clocks per run before the watchdog stops it
  watchdog_periods: 3       # no write for 3 periods (30 ms): an independent watchdog zeroes the
                            # drives, even while the control loop is blocked (rwip.rig.watchdog)
  i_max: ${plant.i_max}     # A, clamp at the output (at most the drives' plant.i_max)
sensors:                    # calibration: the twin synthesises, the DAQ decodes with it
  encoder_ppr: 2048         # AMT102 DIP setting; X4 decoding -> 8192 counts/rev
  gyro_v_per_rad_s: 0.0630  # VEX yaw-rate gyro, 1.1 mV per deg/s
  gyro_zero_v: [1.5, 1.5]   # V at zero rate (body x, body y); re-estimated at rest
  ai_range: 5.0             # V, +-range of the gyro inputs (16-bit)
  ao_v_per_a: 2.0           # V per A at the DEC set-point input
  ao_offset_v: 0.0          # V meaning 0 A
  ao_range: 10.0            # V, +-range of the analog outputs
  wheel_speed_tau: 0.02     # s, low-pass on wheel-encoder differences
  gyro_zero_samples: 50     # ticks at rest averaged for the gyro zero
twin:
  seed: 11
  truth:                    # hidden from identification; the rest is plant.params (CAD)
    k1: 12.9
    k2: 6.6
    b1: 0.085
    b2: 0.125
    b_w1: 1.2e-4
    b_w2: 0.9e-4
    theta1_0: 0.004         # rad, spring rest offsets (docs/errata.md E7)
    theta2_0: -0.007
  gyro_noise: 0.01          # rad/s rms
  gyro_bias: [0.02, -0.015] # rad/s (body x, body y), unknown to the estimator
  adc_bits: 16
  delay_steps: 1            # one-sample actuation delay
  substeps: 2               # RK4 steps per control period in the twin
  weight_mass: 0.05         # kg per weight (§2.2)
  weight_radius: 0.015      # m
  weight_thickness: 0.009   # m per weight
sysid:
  displacement: 0.15        # rad, initial displacement of the free responses
  duration: 6.0             # s per free response
  pulse_current: 1.0        # A
  pulse_time: 0.5           # s
  spindown_time: 20.0       # s per wheel spin-down record
  spindown_min_speed: 2.0   # rad/s, slower samples are not fitted
trials:
  masses_g: [0, 100, 200, 300]
  n_positions: 10
  policies: [fnn_nominal, fnn_robust, lstm_robust]
  duration: 4.0             # s
  theta_max: 0.3            # rad, initial positions uniform in [-theta_max, theta_max]^2
  seed: 5
daq: null                   # rig=daq: conf/rig/daq.yaml's channel map
operator: false             # true on the real rig: prompt the operator before every record and trial
