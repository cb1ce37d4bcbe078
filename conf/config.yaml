# rwip configuration: the single source of truth. params.yaml is generated from it
# (DVC's Hydra composition); never edit params.yaml by hand.
defaults:
  - plant: nominal
  - ocp: stabilising
  - sampling: thesis
  - filter: thesis
  - model: thesis
  - train: thesis
  - evaluate: thesis
  - robustness: thesis
  - rig: twin
  - tracking: mlflow
  - parallel: local
  - shards: default
  - scale: thesis
  - _self_
  - override hydra/launcher: joblib
key: null
