# Network architectures (§4.2.2-4.2.3).
fnn:
  hidden: [128, 128, 128]
  activation: relu
rnn:
  hidden: 128
  layers: 2
  head: [128, 128]
  dropout: 0.0
  window: 10
lstm:
  hidden: 128
  layers: 2
  head: [128, 128]
  dropout: 0.25
  window: 10
  with_currents: false   # also feed the past currents
