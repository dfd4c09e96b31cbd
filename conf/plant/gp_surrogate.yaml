# The paper's simulation protocol (docs/plants.md, Section IV): a GP "true model" fitted on D1
# steps by sampling x_{t+1} ~ N(mu(x_t, u), Sigma); the controller's initial data come from D2.
# Record the datasets first (data/README.md):
#   python scripts/record_dataset.py actuator=A plant=sim        # -> data/A/D1.csv, D2.csv
#   python run.py plant=gp_surrogate
# Relative paths are resolved against the project root, not the working directory.
_target_: pmoloc.config.builders.surrogate.build_gp_surrogate  # what builds this section (pmoloc/config/builders/surrogate.py)
name: gp_surrogate
dataset: data/${actuator.name}/D1.csv       # D1: the true model's training data (>= 100 rows)
init_dataset: data/${actuator.name}/D2.csv  # D2: the controller's initial data; null = N random actions
seed: ${seed}          # sampling noise, re-seeded by every reset
dt: 0.1                # control period, s (10 Hz); must match the datasets' sampling period
sample: true           # false = step with the GP mean (deterministic)
cache: true            # keep fitted hyperparameters beside D1 (D1.gp.json); refitted when stale
