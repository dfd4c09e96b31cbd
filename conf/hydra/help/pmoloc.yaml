# `python run.py --help`: the project's help (Hydra's hydra.help template; conf/config.yaml
# selects it). $APP_CONFIG_GROUPS is filled in by Hydra from conf/; a literal dollar is $$.
app_name: run.py
header: |
  ${hydra.help.app_name}: one closed-loop experiment of learning-based control of a soft
  pneumatic actuator (PMOLOC, PILCO, ILMPC on a simulator, the GP surrogate or a rig).
  Prints one line per iteration and a summary; logs the run to MLflow (sqlite:///mlflow.db at
  the project root unless mlflow.tracking_uri or $$MLFLOW_TRACKING_URI says otherwise) and
  writes config.yaml, summary.json, timeseries.csv and tracking.png to its output directory.

  Usage: python run.py [-m] [group=option ...] [key=value ...]
footer: |
  More: python run.py --cfg job (the composed config), --cfg job --resolve (resolved),
  --hydra-help (Hydra's own options); README.md ("Commands", "Adding a controller",
  "Adding an actuator"); docs/command-line.md (the command-line contract).
template: |
  ${hydra.help.header}
  == Config groups (group=option) ==
  $APP_CONFIG_GROUPS
  hydra/launcher: basic (default: jobs one after the other), joblib (parallel, one job per
  core; hydra.launcher.n_jobs=N), slurm (a SLURM cluster through submitit)

  == Main keys (key=value) ==
  seed                        every random source, each from its own stream (pmoloc.seeding)
  smoke                       true | false: a shrunken run (3 short steps, 40 initial samples)
  actuator.{u_min,u_max}      safe command range, kPa
  actuator.{x_min,x_max}      safe angle range, deg
  actuator.physics.*          the simulator's physics (p0, theta_max, curve, tau_valve, ...)
  controller.sigma_c          PMOLOC: saturating-cost width σc (normalised angle)
  controller.error_gain       PMOLOC: virtual-action gain λ
  controller.num_candidates   PMOLOC: candidate actions M (1 to 100000)
  controller.candidates       PMOLOC: grid | random
  controller.cost             PMOLOC: saturating | quadratic
  controller.variance         PMOLOC: s² in E[C]: total (model + noise) | latent (model only)
  controller._target_         what builds the controller (an import path: my_module.MyClass)
  loop.num_init_samples       N, random actions before the first learning
  loop.tolerance              ε, relative error counted as converged
  loop.stop_on_converge       stop at the first converged iteration (Algorithm 1's "until")
  reference.num_steps         random_steps: number of step commands (= iterations)
  reference.step_duration_s   random_steps, steps: seconds per command
  reference.{low,high}        random_steps, varying: range of the commands, deg
  reference.values            steps: the commanded angles, e.g. [66.3,114.6,25.9]
  plant.dt                    control period, s (the controller gets it too)
  plant.unit                  sim: fabrication unit (null = the nominal design)
  plant.block_angle           sim: blocking contact angle, deg, within [x_min, x_max] (Fig. 8)
  plant.port                  hardware: the rig's serial port
  plant.watchdog_ms           hardware: board watchdog, vents without a SET for this long (0 off)
  plant.dataset               gp_surrogate: D1, the true model's data (data/<actuator>/D1.csv)
  mlflow.tracking_uri         the MLflow store (default sqlite:///<project>/mlflow.db)
  mlflow.experiment           the MLflow experiment (default: runs)

  Every number must be finite (inf and nan are refused, naming the key, before anything runs).

  == Exit status ==
  0 done; 2 a bad config value (one line naming the key; nothing logged); 1 another error
  before the run (the MLflow store, the output directory: one line), or a failed run; 130
  interrupted (Ctrl-C, SIGTERM, SIGHUP: the plant vents, the run is KILLED). A multirun runs
  every job whatever the others do (a failed job is a FAILED child run with its reason) and
  exits 1 after the last if a job failed, with one summary line; a signal ends the sweep, its
  parent run KILLED.

  == Examples ==
  python run.py                                         # PMOLOC on simulated actuator A
  python run.py actuator=B controller=pilco             # PILCO on actuator B
  python run.py controller.sigma_c=0.2 smoke=true       # change a key; a quick run
  python run.py reference=steps reference.values=[66.3,114.6,25.9]   # given step commands
  python run.py plant=gp_surrogate                      # the paper's GP-surrogate protocol
  python run.py -m controller.error_gain=0.01,0.1,0.3   # a multirun: one MLflow run each
  python run.py -m sweep=sigma_c hydra/launcher=joblib  # a named sweep, in parallel
  python run.py controller=mine                         # your conf/controller/mine.yaml

  ${hydra.help.footer}
