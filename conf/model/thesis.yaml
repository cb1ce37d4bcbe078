# Network architectures (§4.2.2-4.2.3).
fnn:
  hidden: [128, 128, 128]
  activation: relu
  window: 1              # steps of history in the input, flattened (1: the state alone, the thesis's FNN)
  with_currents: false   # also feed the past currents (with window > 1: lets the net tell plants apart)
rnn:
  hidden: 128
  layers: 2
  head: [128, 128]
  dropout: 0.0
  window: 10             # mode=window only
  with_currents: false   # also feed the past currents
  mode: stateful         # stateful: (h) carried between control steps | window: re-run the window each step
  chunk: 100             # stateful training: truncated BPTT over 100-step chunks, state carried (0: whole trajectories)
lstm:
  hidden: 128
  layers: 2
  head: [128, 128]
  dropout: 0.25
  window: 10             # mode=window only
  with_currents: false   # also feed the past currents
  mode: stateful         # stateful: (h, c) carried between control steps | window: re-run the window each step
  chunk: 100             # stateful training: truncated BPTT over 100-step chunks, state carried (0: whole trajectories)
