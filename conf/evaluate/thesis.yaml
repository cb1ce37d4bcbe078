# Closed-loop evaluation (§4.3.1).
policies: [free, lqr, ocp_replay, mpc, fnn_nominal, rnn_nominal, lstm_robust]
extra_policies: []      # paths to TorchScript/ONNX files
sets: [nominal, perturbed]
n_test: 500
table_n: 100            # trajectories for Tables 4.2-4.3
success:
  window: 0.5           # s at the end
  theta_max: 0.035      # rad
  thetadot_max: 0.1     # rad/s
  blowup: 100.0         # |state| above which a run counts as blown up
mpc:
  n_traj: 20
  horizon: 1.0          # s
  recompute_every: 1
