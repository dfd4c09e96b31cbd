# PILCO (Deisenroth & Rasmussen; pilco-matlab V0.9, commit a0b48b7), the Fig. 9a baseline,
# at pilco-matlab's settings as the paper ran it (docs/baselines.md); [name] = the pilco-matlab
# setting each key mirrors. The policy is re-optimised once per reference step, for its target.
# A faster, weaker variant for quick looks: controller=pilco_fast (not a baseline).
_target_: pmoloc.config.builders.pilco.build_pilco  # what builds this section (pmoloc/config/builders/pilco.py)
name: pilco
horizon: 30                 # H, prediction steps of 0.1 s (3 s)                      [H]
num_basis: 100              # RBF centres of the policy (a mean-of-GP, congp)          [nc]
cost_width: 0.01            # saturating-cost width on the normalised angle (the paper's) [cost.width]
line_searches: 75           # (L-)BFGS iterations per optimisation, one line search each [opt.length]
evals_per_line_search: 30   # the most evaluations of one line search                  [opt.MFEPLS]
max_evals: null             # cap on evaluations per optimisation (null: 75 x 30, none)
squash: gsat                # gsat ((9 sin z + sin 3z)/8) | gsin                      [@gSat]
init_state_std: 0.01        # x_0 ~ N(x_now, std² I), normalised state units           [S0]
init_centres: grid          # grid (10 x 10 over [0.05, 0.95]²) | sobol                [policy.p.inputs]
init_lengthscale: 0.15      # initial policy lengthscales, normalised state units     [policy.p.hyp]
policy_input_noise: false   # V0.9's half-noise on the policy input; HEAD comments it out [propagate.m]
objective: log              # log: -log(H - J), same minimisers, a gradient where J saturates | linear: J (value.m)
resolution: 1.0             # valve resolution, kPa
threads: 1                  # policy-search torch threads (speed only: the same bits on any count)
seed: ${seed}
model:                      # the GP dynamics model (pmoloc/models/gp.py)              [dynmodel]
  noise_floor: 1.0e-8       # a numerical guard only (fits learn ~5e-6 here)           [none]
  first_iters: 300          # L-BFGS iterations per fit (train.m: 300 line searches)   [train(.., [300 500])]
  refit_iters: 300          # the same for every later fit, warm-started (as train.m)
  curb_weight: total        # hypCurb added to the full NLML (not to NLL / N)          [hypCurb.m]
  hyper_points: null        # hyperparameters learned on all data                      [full GP]
  trainer: analytic         # analytic | gpytorch
