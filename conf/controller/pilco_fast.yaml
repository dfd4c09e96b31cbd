# PILCO with fast, weaker settings: 10 cost evaluations per optimisation,
# Sobol centres with lengthscale 1.0, V0.9's policy-input noise, the log objective, a binding
# noise floor and short GP training. Minutes faster and much weaker than controller=pilco
# (see reports/fig9a.md): for quick looks and smoke tests, never the paper's baseline.
defaults:
  - pilco
  - _self_
name: pilco_fast
line_searches: 10
max_evals: 10
init_centres: sobol
init_lengthscale: 1.0
policy_input_noise: true
objective: log
model:
  noise_floor: 1.0e-4
  first_iters: 60
  refit_iters: 5
  curb_weight: per_point
