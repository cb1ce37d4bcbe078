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
jobs:
  fnn_nominal: {arch: fnn, nominal: 4800, perturbed: 0}
  rnn_nominal: {arch: rnn, nominal: 4800, perturbed: 0}
  lstm_robust: {arch: lstm, nominal: 2000, perturbed: 7000}
