# The real rig: two NI PCIe-6259 (Dev1, Dev2, joined by a RTSI cable registered in
# NI MAX), four AMT102 encoders, two VEX gyros, two DEC drives in current mode.
# Everything else (rate, safety, calibration, sysid, trials) as in twin.yaml.
defaults:
  - twin
  - _self_
kind: daq
daq:
  encoders:                 # angular-encoder channels, X4, sensors.encoder_ppr
    theta1: {counter: Dev1/ctr0, sign: 1}   # link, about the base y axis
    theta2: {counter: Dev1/ctr1, sign: 1}   # link, about the body x axis
    phi1: {counter: Dev2/ctr0, sign: 1}     # wheel 1 (relative to the pendulum)
    phi2: {counter: Dev2/ctr1, sign: 1}     # wheel 2
  gyros: [Dev1/ai0, Dev1/ai1]   # body-x gyro (-> theta2_dot), body-y gyro (-> theta1_dot)
  gyro_terminal: RSE
  currents: [Dev1/ao0, Dev1/ao1] # DEC set points of drives 1, 2
  sample_clock: /Dev1/ai/SampleClock   # counters and outputs follow the AI clock
  timeout: 1.0              # s, longest wait for one sample
  late_tolerance: 0.5       # a tick more than 1.5 periods after the previous is late
operator: true              # prompt before every record and trial (set mass, place pendulum)
