# One closed-loop experiment (docs/command-line.md). Compose with overrides, e.g.
#   python run.py actuator=B controller=pmoloc reference.num_steps=5
defaults:
  - actuator: A
  - controller: pmoloc
  - plant: sim
  - reference: random_steps
  - mlflow: default
  - sweep: null   # a named sweep (conf/sweep/); not optional: an unknown name is an error
  - _self_
  - override hydra/help: pmoloc   # python run.py --help (conf/hydra/help/pmoloc.yaml)

seed: 0
# A shrunken run for tests and quick looks (see pmoloc/config/smoke.py for what it changes).
smoke: false

loop:
  num_init_samples: ${actuator.tuning.num_init_samples}  # N, random actions before learning
  tolerance: 0.01                                         # ε, relative error that counts as converged
  stop_on_converge: false                                 # Algorithm 1's "until"; default: run every step
  background_learning: ${oc.select:plant.realtime,false}  # learn while the old model acts (rigs)
  learn: true                                             # false: learn once, on the initial data (a no-learning arm)
  seed: ${seed}
  init_low: ${actuator.u_min}    # range of the random initial actions, kPa
  init_high: ${actuator.u_max}

hydra:
  job_logging:   # warnings to the console only: the console is the run's log (no empty run.log)
    handlers:
      file:
        delay: true   # opened on a first record, and the root logger sends it none
    root:
      handlers: [console]
  job:
    chdir: false
    config:
      override_dirname:   # names of sweep members' MLflow runs: their overrides
        exclude_keys: [mlflow.tracking_uri, mlflow.experiment, hydra.sweep.dir, hydra.run.dir]
  callbacks:
    mlflow_sweep:   # a multirun gets one MLflow parent run; its jobs are nested runs
      _target_: pmoloc.integrations.hydra_callbacks.MlflowSweepCallback
  # Microseconds: two runs (or sweeps) started in the same second get
  # directories of their own; names are made path-safe (no "/", no ".."); a directory another
  # run holds is refused, not shared (pmoloc.tracking.paths.DirClaim).
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}_${pmoloc.safe:${actuator.name}}_${pmoloc.safe:${controller.name}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
