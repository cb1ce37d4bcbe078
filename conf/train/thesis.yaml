# Imitation learning (§4.2.2-4.2.3).
optimizer: rmsprop
lr: 8.0e-4
epochs: 100
batch_size: 2048          # thesis silent; the fastest on 2 cores (benchmarks/training.py)
val_fraction: 0.1
seed: 0
device: auto            # auto | cpu | cuda
num_threads: 1          # torch CPU threads (0: all cores); 1 = same numbers on any machine, and
                        # fastest for these small matrices on a shared 2-core box (benchmarks/training.py)
drop_final: 1.0         # s at the end of each trajectory left out of the loss: the 4 s optimum's end
                        # arcs, which a stateful net learns and which undamp its final window
                        # (docs/training.md, "The end of the horizon"); 0: all of it, as the thesis
select:                 # which epoch becomes the model (rwip.training.selection)
  by: closed_loop       # closed_loop: best success in closed loop from the validation trajectories'
                        # initial states (as `evaluate` scores it); val_loss: lowest MSE (thesis).
                        # Teacher-forced MSE does not rank closed-loop settling (docs/training.md).
  every: 1              # epochs between closed-loop checks
  n_traj: 0             # validation trajectories per check (0: all of them)
  patience: 25          # stop after 25 epochs without a better checkpoint (0: run every epoch)
jobs:
  fnn_nominal: {arch: fnn, nominal: 4800, perturbed: 0}
  rnn_nominal: {arch: rnn, nominal: 4800, perturbed: 0}
  lstm_robust: {arch: lstm, nominal: 2000, perturbed: 7000}
