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
drop_final: 0.0         # s at the end of each trajectory left out of the loss. 0 (all of it, as the
                        # thesis): the default expert is stabilising to its end. 1.0 for data of
                        # ocp=thesis_4s, whose end arcs a stateful net learns and which undamp its
                        # final window (docs/training.md, "The end of the horizon")
select:                 # which epoch becomes the model (rwip.training.selection)
  by: closed_loop       # closed_loop: best success in closed loop from the validation trajectories'
                        # initial states (as `evaluate` scores it); val_loss: lowest MSE (thesis).
                        # Teacher-forced MSE does not rank closed-loop settling (docs/training.md).
  every: 1              # epochs between closed-loop checks
  n_traj: 0             # validation trajectories per check (0: all of them)
  patience: 25          # stop after 25 epochs without a better checkpoint (0: run every epoch)
aggregate:               # closed-loop data aggregation (DAgger) of the jobs with `aggregate: true`
                         # (rwip.training.aggregate; docs/training.md, "Closed-loop data aggregation")
  rounds: 1              # each: roll the network out, label the visited states with the expert, fine-tune;
                         # one round costs ~50 min for the LSTM job at thesis scale on 2 shared cores
                         # (docs/training.md). lstm_robust aggregates; switch another job on with
                         # train.jobs.<job>.aggregate=true (its first fit is resumed, not retrained)
  rollouts: 200          # closed-loop rollouts per round, random states, plants from `plants`
  candidates: null       # rollouts simulated to label the `rollouts` least settled of them (the network's
                         # failures first); null: label every rollout drawn. 1000 helps the LSTM less than
                         # the wider `plants` below, and makes the FNN worse (docs/training.md,
                         # "2026-12-18, night" and "evening")
  label_every: 20        # control steps between expert labels along a rollout (0.2 s; ~0.1 s a label)
  epochs: 6              # fine-tuning epochs per round, kept by train.select like the first fit; of 10, the
                         # wide round's selection kept epoch 6 (docs/training.md, "2026-12-18, night"), and
                         # of 12 from another first fit epoch 6 again ("2026-12-20")
  weight: 1.0            # loss weight of a rollout's labelled steps against the data's (1: a rollout counts
                         # like one OCP trajectory of its length); 4 is worse everywhere, the box's heavy,
                         # soft corner 81.5 -> 64 % (docs/training.md, "2026-12-20"). Only the fine-tuning
                         # depends on it: the round's shards are re-used at any weight
  shard_size: 25         # rollouts per Parquet shard / Dask task
  seed: 7
  plants:                # domain randomisation of the rollouts (independent of robustness.*). Wider than the
                         # training data's box (sampling.perturbation: mass [0, 0.3], springs [0.8, 1]):
                         # against that box, the LSTM's round lifts its box's heavy, soft corner 60.5 -> 77 %
                         # and the random changed-parameter states 98.6 -> 99.2 % ("2026-12-18, night");
                         # the heavy, soft plants alone ([0.15, 0.45] x [0.7, 0.9]) are worse ("2026-12-20")
    mass_frac: [0.0, 0.45]
    spring_scale: [0.7, 1.0]
    friction_scale: ${sampling.perturbation.friction_scale}
    rest_offset: [0.0, 0.0]   # rad, theta1_0 and theta2_0 each uniform in it (the twin's: 0.004, -0.007)
    sensor_noise: 0.0         # rad/s rms on the measured rates (the twin's gyro: 0.01)
    delay_steps: 0            # 1: the current acts one control period late, as on the twin
parallel_jobs: 2         # jobs trained at once: the first train stage that runs also trains the other
                         # out-of-date jobs, each in its own process and work folder, and their stages then
                         # only export (rwip.training.concurrent; the same weights as one at a time, tested).
                         # 1: one job per stage, one after another
jobs:                    # first n trajectories of each clean training set; aggregate: run train.aggregate
                         # after the first fit; max_epochs: a cap on train.epochs for this job (null: none)
  fnn_nominal: {arch: fnn, nominal: 4800, perturbed: 0, aggregate: false, max_epochs: null}
  rnn_nominal: {arch: rnn, nominal: 4800, perturbed: 0, aggregate: false, max_epochs: null}
  # An FNN on the changed-parameter data: the memoryless ablation of lstm_robust. It settles 98.2 % of the
  # changed-parameter benchmark states. No aggregation round: on three draws a round left this FNN equal or
  # worse, however its rollouts were chosen (docs/training.md, "2026-12-18, evening").
  fnn_robust: {arch: fnn, nominal: 2000, perturbed: 7000, aggregate: false, max_epochs: null}
  # The robust NN (evaluate.roles.robust_nn), the thesis's LSTM on the same data: at most 12 epochs (65-160 s
  # each here), as its closed-loop validation success stays within 82-93 % from the first epoch on; of 20, the
  # selection kept epoch 12, so on the same data 12 give the same weights in 60 % of the time (docs/training.md). One
  # aggregation round follows, on plants from the wider box above. It lifts the LSTM from 90.4 to 99.2 % of the
  # changed-parameter benchmark states, above the FNN at the box's heavy, soft corner and outside the box
  # (docs/training.md, "2026-12-18, night").
  lstm_robust: {arch: lstm, nominal: 2000, perturbed: 7000, aggregate: true, max_epochs: 12}
