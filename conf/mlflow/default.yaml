# MLflow tracking (docs/conventions.md). null: $MLFLOW_TRACKING_URI, else sqlite:///<project>/mlflow.db
tracking_uri: null
experiment: runs
run_name: ${controller.name}-${actuator.name}-seed${seed}
