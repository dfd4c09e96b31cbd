# @package _global_
# Optuna tuning of PMOLOC's σc and λ for one actuator (pmoloc/integrations/tune.py):
#   python run.py -m +tune=pmoloc hydra/sweeper=optuna actuator=B
#   python run.py -m +tune=pmoloc hydra/sweeper=optuna actuator=B tune.trials=40 'tune.seeds=[1000,1001]'
#   python -m pmoloc.tune export pmoloc-B actuator=B      # the best values as a tuning: block
# Add to the search space on the command line, e.g.
#   'hydra.sweeper.params.controller.num_candidates=int(interval(50, 300))'
defaults:
  - override /controller: pmoloc
  - override /hydra/sweeper: optuna

tune:
  study: pmoloc-${actuator.name}   # optuna study name: the same name continues the study
  storage: null                    # optuna storage URL; null: optuna.db beside the MLflow SQLite file
  trials: 30                       # trials this sweep adds to the study
  seeds: [1000, 1001, 1002]        # K seeds of every trial (held-out evaluation seeds: 2000+)
  sampler_seed: 0                  # TPE's seed
  pruner:                          # median stopping over the trial's iterations (pmoloc.integrations.tune.running_median_pruner)
    enabled: true
    n_startup_trials: 5            # completed trials before any pruning
    n_warmup_steps: 5              # the first iterations of a trial are never pruned
    interval_steps: 1
  enqueue:                         # a new study's first trials: the hand-set values
    - controller.sigma_c: ${actuator.tuning.sigma_c}
      controller.error_gain: ${actuator.tuning.error_gain}
  trial: null                      # set per job by the sweeper (the optuna trial number)

mlflow:
  experiment: tune-${actuator.name}

hydra:
  sweeper:
    _target_: hydra_plugins.pmoloc_optuna.PmolocOptunaSweeper
    direction: minimize
    study_name: ${tune.study}
    storage: ${tune.storage}
    n_trials: ${tune.trials}
    n_jobs: 1
    sampler:                       # Hydra's TPESamplerConfig, built without optuna 4's deprecated options
      _target_: pmoloc.integrations.tune.tpe_sampler
      seed: ${tune.sampler_seed}
    params:
      controller.sigma_c: tag(log, interval(0.005, 2.0))
      controller.error_gain: tag(log, interval(0.001, 0.5))
