# Closed-loop evaluation (§4.3.1). Documented in docs/evaluation.md.
# Built-in policies: free (zero current), lqr (discrete LQR of the nominal plant), lqr_true
# (the LQR of each test plant's own linearisation: an oracle),
# ocp_replay (the OCP's open-loop currents), mpc (receding-horizon OCP); any other
# name is a trained model under models/<name>.
policies: [free, lqr, lqr_true, ocp_replay, mpc, fnn_nominal, rnn_nominal, fnn_robust, lstm_robust]
extra_policies: []      # paths to TorchScript (.pt) / ONNX (.onnx) files or model folders
sets: [nominal, perturbed]
n_test: 500             # first n_test held-out trajectories of each set
table_n: 100            # first table_n of them for Tables 4.2-4.3
success:                # fixed default (issue 5): do not loosen to meet a target
  window: 0.5           # s at the end of the horizon
  theta_max: 0.035      # rad (2°), |theta1|, |theta2| over the window
  thetadot_max: 0.1     # rad/s, |theta1_dot|, |theta2_dot| over the window
  blowup: 100.0         # |theta|, |theta_dot| (rad, rad/s) above which a run blew up
mpc:
  n_traj: 20            # first n_traj trajectories of each set (MPC is slow)
  horizon: 1.0          # s
  recompute_every: 1    # steps between re-solves
  max_cpu_time: 2.0     # s per solve (ocp.max_cpu_time is for offline solves); past it the
                        # last iterate is applied and the solve counted as not converged
roles:                  # which policy stands for which thesis network
  nominal_nn: fnn_nominal
  rnn_nn: rnn_nominal
  robust_nn: lstm_robust  # the thesis's network; fnn_robust is its memoryless ablation (docs/training.md)
response_traj: 0        # nominal test trajectory shown in Figs 4-3/4-4
backend: onnx            # runtime of trained models/<name> folders: onnx | torchscript | torch
torch_threads: 1        # torch intra-op threads (0: torch's default); 1 is fastest for
                        # batched small networks on a shared CPU (benchmarks/evaluation.py)
