# MLflow: embedded store by default; MLFLOW_TRACKING_URI overrides `uri`.
enabled: true
uri: sqlite:///mlflow.db
artifact_location: mlruns
experiment: rwip
