# PMOLOC (the paper's method, docs/method.md) with the saturating cost.
_target_: pmoloc.config.builders.pmoloc.build_pmoloc  # what builds this section (pmoloc/config/builders/pmoloc.py)
name: pmoloc
sigma_c: ${actuator.tuning.sigma_c}              # σc, cost width (normalised angle)
error_gain: ${actuator.tuning.error_gain}        # λ, virtual-action gain
num_candidates: ${actuator.tuning.num_candidates} # M
candidates: grid                                 # grid | random
cost: saturating                                 # saturating | quadratic
variance: total                                  # in E[C]: total (model + noise) | latent (model)
resolution: 1.0                                  # valve resolution, kPa
virtual_limit: 1.0                               # |v| bound, normalised control units
online_updates: false                            # add each new sample to the GP at once
seed: ${seed}
model:                                           # the GP dynamics model (pmoloc/models/gp.py)
  noise_floor: 1.0e-6
  first_iters: 60
  refit_iters: 5
  trainer: analytic                              # analytic | gpytorch
  max_points: 1000                               # data budget of long runs (null: all data)
  hyper_points: 150                              # hyperparameters learned on this many (null: all)
  history: 0                                     # NARX: past (angle, pressure, u) in the input, 0-5
