# rwip pipeline. Each stage is `python -m rwip.stages.<stage>` run on the composed,
# tracked params.yaml (generated from conf/ by DVC's Hydra composition).
# Stage outputs are listed file by file so that each stage's metrics.json can sit in
# the stage's own folder. No output but check_config's stamp is `persist`: interrupted
# stages resume from their work folders under .rwip/work (not outputs), so DVC's run
# cache records and restores every stage run (rwip.staging; README, "What to commit").
# Code deps (src/...) are exactly the modules a stage's module imports, transitively,
# except the infrastructure that decides where and whether a stage runs but not what it
# computes (errors, paths, work folders, MLflow, Dask, validation; the list and why:
# tests/unit/test_architecture.py, which checks every stage). After moving code, print
# the lists with `python tests/unit/test_architecture.py --deps`.
stages:
  # Upstream of everything (sysid_record depends on its constant output): a bad value
  # composed by `dvc exp run -S` stops here, before DVC removes any stage's outputs.
  # The stamp alone is `persist`, so that a rejected value does not even remove it (this
  # 3-second stage is then always run, never taken from the run cache).
  check_config:
    cmd: python -m rwip.stages.check_config --params params.yaml
    deps:
      - src/rwip/ocp
      - src/rwip/plant
      - src/rwip/casadi_build.py
      - src/rwip/config/__init__.py
      - src/rwip/config/base.py
      - src/rwip/config/load.py
      - src/rwip/config/rig.py
      - src/rwip/config/schema.py
      - src/rwip/config/training.py
      - src/rwip/criteria.py
      - src/rwip/data/shards.py
      - src/rwip/locking.py
      - src/rwip/data/trajectories.py
      - src/rwip/errors.py
      - src/rwip/evaluation/__init__.py
      - src/rwip/evaluation/data.py
      - src/rwip/evaluation/rollout.py
      - src/rwip/evaluation/stats.py
      - src/rwip/interrupts.py
      - src/rwip/parallel.py
      - src/rwip/paths.py
      - src/rwip/policies/__init__.py
      - src/rwip/policies/base.py
      - src/rwip/stages/check_config.py
    params:
      - params.yaml:
    outs:
      - data/check_config/valid.txt: {persist: true}

  sysid_record:
    cmd: python -m rwip.stages.sysid_record --config-dir . --config-name params
    deps:
      - data/check_config/valid.txt
      - src/rwip/plant
      - src/rwip/casadi_build.py
      - src/rwip/data/episodes.py
      - src/rwip/policies/__init__.py
      - src/rwip/policies/base.py
      - src/rwip/rig/__init__.py
      - src/rwip/rig/base.py
      - src/rwip/rig/daq.py
      - src/rwip/rig/episode.py
      - src/rwip/rig/recording.py
      - src/rwip/rig/safety.py
      - src/rwip/rig/session.py
      - src/rwip/rig/twin.py
      - src/rwip/rig/watchdog.py
      - src/rwip/stages/sysid_record.py
      - src/rwip/sysid/fit.py
    params: [plant.params, plant.i_max, plant.wheel_speed_max, plant.mass_holder_height, rig]
    outs:
      - data/sysid_record/free_theta1.parquet
      - data/sysid_record/free_theta2.parquet
      - data/sysid_record/spindown_w1.parquet
      - data/sysid_record/spindown_w2.parquet
      - data/sysid_record/records.json
    metrics:
      - data/sysid_record/metrics.json: {cache: false}

  identify:
    cmd: python -m rwip.stages.identify --config-dir . --config-name params
    deps:
      - data/sysid_record/free_theta1.parquet
      - data/sysid_record/free_theta2.parquet
      - data/sysid_record/spindown_w1.parquet
      - data/sysid_record/spindown_w2.parquet
      - data/sysid_record/records.json
      - src/rwip/report/thesis_values.yaml
      - src/rwip/plant
      - src/rwip/sysid
      - src/rwip/casadi_build.py
      - src/rwip/data/episodes.py
      - src/rwip/stages/identify.py
      - src/rwip/thesis.py
    params: [plant.params, rig.sysid]
    outs:
      - data/identify/plant.yaml
      - data/identify/table_4_1.csv
      - data/identify/table_4_1.json
    metrics:
      - data/identify/metrics.json: {cache: false}
    plots:
      - data/identify/fig_4_2.png

  generate:
    foreach: [nominal, perturbed]
    do:
      cmd: python -m rwip.stages.generate --config-dir . --config-name params key=${item}
      deps:
        - data/identify/plant.yaml
        - src/rwip/ocp
        - src/rwip/plant
        - src/rwip/casadi_build.py
        - src/rwip/criteria.py
        - src/rwip/data/shards.py
        - src/rwip/locking.py
        - src/rwip/data/trajectories.py
        - src/rwip/policies/__init__.py
        - src/rwip/policies/base.py
        - src/rwip/stages/generate.py
      # Not `parallel`: the data do not depend on the worker count or the cluster.
      params:
        - plant
        - ocp
        - sampling.seed
        - sampling.theta_max
        - sampling.thetadot_max
        - sampling.phidot_max
        - sampling.perturbation
        - sampling.sets.${item}
        - sampling.shard_size
      outs:
        - data/ocp/${item}/steps
        - data/ocp/${item}/meta
      metrics:
        - data/ocp/${item}/metrics.json: {cache: false}

  filter:
    foreach: [nominal, perturbed]
    do:
      cmd: python -m rwip.stages.filter --config-dir . --config-name params key=${item}
      deps:
        - data/ocp/${item}/steps
        - data/ocp/${item}/meta
        - src/rwip/report/thesis_values.yaml
        - src/rwip/ocp
        - src/rwip/plant
        - src/rwip/casadi_build.py
        - src/rwip/criteria.py
        - src/rwip/data/filtering.py
        - src/rwip/data/shards.py
        - src/rwip/locking.py
        - src/rwip/data/split.py
        - src/rwip/data/trajectories.py
        - src/rwip/policies/__init__.py
        - src/rwip/policies/base.py
        - src/rwip/stages/filter.py
        - src/rwip/thesis.py
      params:
        - filter
        - ocp
        - sampling.sets.${item}
      outs:
        - data/clean/${item}/train.parquet
        - data/clean/${item}/train_meta.parquet
        - data/clean/${item}/test.parquet
        - data/clean/${item}/test_meta.parquet
        - data/clean/${item}/rules.csv
      metrics:
        - data/clean/${item}/metrics.json: {cache: false}

  train:
    foreach:
      fnn_nominal: {arch: fnn}
      rnn_nominal: {arch: rnn}
      fnn_robust: {arch: fnn}
      lstm_robust: {arch: lstm}
    do:
      cmd: python -m rwip.stages.train --config-dir . --config-name params key=${key}
      deps:
        - data/clean/nominal/train.parquet
        - data/clean/nominal/train_meta.parquet
        - data/clean/perturbed/train.parquet
        - data/clean/perturbed/train_meta.parquet
        - src/rwip/ocp
        - src/rwip/plant
        - src/rwip/casadi_build.py
        - src/rwip/criteria.py
        - src/rwip/data/shards.py
        - src/rwip/locking.py
        - src/rwip/data/split.py
        - src/rwip/data/trajectories.py
        - src/rwip/data/windows.py
        - src/rwip/evaluation/__init__.py
        - src/rwip/evaluation/data.py
        - src/rwip/evaluation/rollout.py
        - src/rwip/evaluation/stats.py
        - src/rwip/policies/__init__.py
        - src/rwip/policies/base.py
        - src/rwip/policies/exported.py
        - src/rwip/policies/mpc.py
        - src/rwip/policies/networks.py
        - src/rwip/policies/neural.py
        - src/rwip/stages/train.py
        - src/rwip/training/__init__.py
        - src/rwip/training/aggregate.py
        - src/rwip/training/data.py
        - src/rwip/training/job.py
        - src/rwip/training/loop.py
        - src/rwip/training/selection.py
      params:
        - model.${item.arch}
        - train.optimizer
        - train.lr
        - train.epochs
        - train.batch_size
        - train.val_fraction
        - train.seed
        - train.device
        - train.num_threads
        - train.drop_final
        - train.select
        - train.aggregate
        - train.jobs.${key}
        - plant
        - ocp
        - sampling.theta_max
        - sampling.thetadot_max
        - sampling.phidot_max
        - evaluate.success
      outs:
        - models/${key}/weights.pt
        - models/${key}/policy.pt
        - models/${key}/policy.onnx
        - models/${key}/policy.json
        - models/${key}/scaling.json
        - models/${key}/config.yaml
        # the closed-loop aggregation rounds (rounds.json; round-<k>/ shards when the job aggregates)
        - data/aggregate/${key}
      metrics:
        - models/${key}/metrics.json: {cache: false}
      plots:
        - models/${key}/curve.csv: {x: epoch, y: val_loss, cache: false}

  evaluate:
    cmd: python -m rwip.stages.evaluate --config-dir . --config-name params
    deps:
      - data/identify/plant.yaml
      - data/clean/nominal/test.parquet
      - data/clean/nominal/test_meta.parquet
      - data/clean/perturbed/test.parquet
      - data/clean/perturbed/test_meta.parquet
      - models/fnn_nominal
      - models/rnn_nominal
      - models/fnn_robust
      - models/lstm_robust
      - src/rwip/plant
      - src/rwip/policies
      - src/rwip/casadi_build.py
      - src/rwip/criteria.py
      - src/rwip/data/trajectories.py
      - src/rwip/evaluation/__init__.py
      - src/rwip/evaluation/data.py
      - src/rwip/evaluation/figures.py
      - src/rwip/evaluation/mpc.py
      - src/rwip/evaluation/policies.py
      - src/rwip/evaluation/rollout.py
      - src/rwip/evaluation/run.py
      - src/rwip/evaluation/stats.py
      - src/rwip/evaluation/summary.py
      - src/rwip/ocp/__init__.py
      - src/rwip/ocp/base.py
      - src/rwip/ocp/compiled.py
      - src/rwip/ocp/guess.py
      - src/rwip/ocp/naive.py
      - src/rwip/ocp/problem.py
      - src/rwip/ocp/solver.py
      - src/rwip/ocp/transcription.py
      - src/rwip/stages/evaluate.py
    params: [evaluate, ocp, plant, sampling.sets]
    outs:
      - reports/evaluate/results.parquet
      - reports/evaluate/tables
      - reports/evaluate/figures
    metrics:
      - reports/evaluate/metrics.json: {cache: false}
    plots:
      - reports/evaluate/plots/response.csv: {x: t, y: theta1_free, cache: false}
      - reports/evaluate/plots/success_rates.csv:
          {x: success_rate, y: policy, template: bar_horizontal, cache: false}
      - reports/evaluate/plots/cost_ratio.csv: {x: traj_id, y: cost_ratio, template: scatter, cache: false}
      - reports/evaluate/plots/success_plane.csv: {x: theta1_0, y: theta2_0, template: scatter, cache: false}

  # The robustness benchmark: unfiltered random states, the parameter map, and the
  # achievable ceiling (docs/evaluation.md, "Robustness"). The ceiling depends on no
  # model, so retraining never re-solves it.
  ceiling:
    cmd: python -m rwip.stages.ceiling --config-dir . --config-name params
    deps:
      - data/identify/plant.yaml
      - src/rwip/plant
      - src/rwip/casadi_build.py
      - src/rwip/criteria.py
      - src/rwip/data/shards.py
      - src/rwip/locking.py
      - src/rwip/data/trajectories.py
      - src/rwip/evaluation/__init__.py
      - src/rwip/evaluation/ceiling.py
      - src/rwip/evaluation/data.py
      - src/rwip/evaluation/protocols.py
      - src/rwip/evaluation/rollout.py
      - src/rwip/evaluation/stats.py
      - src/rwip/ocp/__init__.py
      - src/rwip/ocp/base.py
      - src/rwip/ocp/compiled.py
      - src/rwip/ocp/guess.py
      - src/rwip/ocp/naive.py
      - src/rwip/ocp/problem.py
      - src/rwip/ocp/solver.py
      - src/rwip/ocp/transcription.py
      - src/rwip/policies/__init__.py
      - src/rwip/policies/base.py
      - src/rwip/stages/ceiling.py
    # Not `parallel`: the verdicts do not depend on the worker count.
    # `ocp` but ocp.terminal, which changes the cost, not what is feasible.
    params:
      - plant
      - ocp.horizon
      - ocp.dt
      - ocp.rk4_substeps
      - ocp.Q
      - ocp.R
      - ocp.u_max
      - ocp.phidot_max
      - ocp.solver
      - ocp.tol
      - ocp.max_iter
      - ocp.compile
      - ocp.guess
      - ocp.fallback
      - sampling.theta_max
      - sampling.thetadot_max
      - sampling.phidot_max
      - sampling.perturbation
      - evaluate.success
      - robustness.seed
      - robustness.random
      - robustness.map
      - robustness.ceiling
    outs:
      - data/ceiling/steps
      - data/ceiling/meta
    metrics:
      - data/ceiling/metrics.json: {cache: false}

  robustness:
    cmd: python -m rwip.stages.robustness --config-dir . --config-name params
    deps:
      - data/identify/plant.yaml
      - data/ceiling/meta
      - models/fnn_nominal
      - models/rnn_nominal
      - models/fnn_robust
      - models/lstm_robust
      - src/rwip/evaluation
      - src/rwip/plant
      - src/rwip/policies
      - src/rwip/casadi_build.py
      - src/rwip/criteria.py
      - src/rwip/data/shards.py
      - src/rwip/locking.py
      - src/rwip/data/trajectories.py
      - src/rwip/ocp/__init__.py
      - src/rwip/ocp/base.py
      - src/rwip/ocp/compiled.py
      - src/rwip/ocp/guess.py
      - src/rwip/ocp/naive.py
      - src/rwip/ocp/problem.py
      - src/rwip/ocp/solver.py
      - src/rwip/ocp/transcription.py
      - src/rwip/stages/robustness.py
    params: [evaluate, ocp, plant, sampling, robustness]
    outs:
      - reports/robustness/results.parquet
      - reports/robustness/tables
      - reports/robustness/figures
    metrics:
      - reports/robustness/metrics.json: {cache: false}

  rig_trials:
    cmd: python -m rwip.stages.rig_trials --config-dir . --config-name params
    deps:
      - data/identify/plant.yaml
      - models/fnn_nominal
      - models/fnn_robust
      - models/lstm_robust
      - src/rwip/report/thesis_values.yaml
      - src/rwip/plant
      - src/rwip/casadi_build.py
      - src/rwip/criteria.py
      - src/rwip/data/episodes.py
      - src/rwip/policies/__init__.py
      - src/rwip/policies/base.py
      - src/rwip/policies/builtin.py
      - src/rwip/policies/exported.py
      - src/rwip/policies/networks.py
      - src/rwip/policies/neural.py
      - src/rwip/policies/replay.py
      - src/rwip/rig/__init__.py
      - src/rwip/rig/base.py
      - src/rwip/rig/daq.py
      - src/rwip/rig/episode.py
      - src/rwip/rig/safety.py
      - src/rwip/rig/session.py
      - src/rwip/rig/trials.py
      - src/rwip/rig/twin.py
      - src/rwip/rig/watchdog.py
      - src/rwip/stages/rig_trials.py
      - src/rwip/thesis.py
    params: [plant, rig, ocp.Q, ocp.R, ocp.dt, evaluate.success, evaluate.roles]
    outs:
      - data/rig_trials/logs
      - data/rig_trials/results.csv
      - data/rig_trials/table_4_5.csv
      - data/rig_trials/table_4_5.json
      - data/rig_trials/table_4_6.csv
      - data/rig_trials/table_4_6.json
    metrics:
      - data/rig_trials/metrics.json: {cache: false}
    plots:
      - data/rig_trials/figures

  report:
    cmd: python -m rwip.stages.report --config-dir . --config-name params
    deps:
      - data/sysid_record/metrics.json
      - data/identify/metrics.json
      - data/identify/table_4_1.json
      - data/identify/fig_4_2.png
      - data/ocp/nominal/metrics.json
      - data/ocp/perturbed/metrics.json
      - data/clean/nominal/metrics.json
      - data/clean/nominal/rules.csv
      - data/clean/perturbed/metrics.json
      - data/clean/perturbed/rules.csv
      - models/fnn_nominal/metrics.json
      - models/rnn_nominal/metrics.json
      - models/fnn_robust/metrics.json
      - models/lstm_robust/metrics.json
      - reports/evaluate/metrics.json
      - reports/evaluate/tables
      - reports/evaluate/figures
      - reports/robustness/metrics.json
      - reports/robustness/tables
      - reports/robustness/figures
      - data/ceiling/metrics.json
      - data/rig_trials/metrics.json
      - data/rig_trials/table_4_5.json
      - data/rig_trials/table_4_6.json
      - data/rig_trials/figures
      - src/rwip/plant
      - src/rwip/report
      - src/rwip/casadi_build.py
      - src/rwip/criteria.py
      - src/rwip/data/trajectories.py
      - src/rwip/evaluation/__init__.py
      - src/rwip/evaluation/data.py
      - src/rwip/evaluation/figures.py
      - src/rwip/evaluation/rollout.py
      - src/rwip/evaluation/stats.py
      - src/rwip/policies/__init__.py
      - src/rwip/policies/base.py
      - src/rwip/policies/builtin.py
      - src/rwip/policies/replay.py
      - src/rwip/stages/report.py
      - src/rwip/thesis.py
    # Only what the text quotes; training hyper-parameters reach it through the models.
    params:
      - plant.params
      - plant.mass_holder_height
      - ocp
      - sampling.theta_max
      - sampling.thetadot_max
      - sampling.phidot_max
      - sampling.perturbation
      - sampling.sets
      - filter
      - model
      - evaluate
      - robustness
      - rig
      - train.jobs
      - scale_name
    outs:
      - reports/report/report.md
      - reports/report/report.html
    metrics:
      - reports/report/metrics.json: {cache: false}

plots:
  - closed_loop_theta1:
      x: t
      y:
        reports/evaluate/plots/response.csv: [theta1_free, theta1_fnn_nominal, theta1_ocp]
  - training_curves:
      x: epoch
      y:
        models/fnn_nominal/curve.csv: [train_loss, val_loss]
        models/rnn_nominal/curve.csv: [train_loss, val_loss]
        models/fnn_robust/curve.csv: [train_loss, val_loss]
        models/lstm_robust/curve.csv: [train_loss, val_loss]
