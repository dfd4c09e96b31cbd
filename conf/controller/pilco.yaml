# PILCO (Deisenroth & Rasmussen; pilco-matlab V0.9), the Fig. 9a baseline (DESIGN §5).
# The policy is re-optimised once per reference step, for the step's target.
_target_: pmoloc.controllers.pilco.build_pilco  # what builds this section (pmoloc/build.py)
name: pilco
horizon: 30                 # H, prediction steps of 0.1 s (3 s)
num_basis: 100              # RBF centres of the policy (a mean-of-GP, pilco's congp)
cost_width: 0.01            # saturating-cost width on the normalised angle (the paper's)
max_evals: 10               # cost+gradient evaluations per optimisation: bounds compute time
squash: gsat                # gsat ((9 sin z + sin 3z)/8) | gsin
init_state_std: 0.01        # x_0 ~ N(x_now, std² I), normalised state units
init_lengthscale: 1.0       # initial policy lengthscales, normalised state units
policy_input_noise: true    # V0.9 propagate.m: the policy sees the state plus half the noise
objective: log              # log: minimise -log(H - J), same minimisers as J | linear: J
resolution: 1.0             # valve resolution, kPa
threads: 1                  # torch threads while learning and optimising (0 = leave as is)
seed: ${seed}
model:                      # the GP dynamics model (pmoloc/models/gp.py)
  noise_floor: 1.0e-4       # a variance: noise sd >= 0.01 (normalised), DESIGN §5's floor
  first_iters: 60
  refit_iters: 5
  hyper_points: null        # hyperparameters learned on all data (PILCO as reported)
  trainer: analytic         # analytic | gpytorch
