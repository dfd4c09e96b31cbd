# Receding-horizon PMOLOC (the paper's future work; pmoloc/controllers/mpc.py): PMOLOC's GP, cost and
# virtual action, deciding a sequence of `horizon` pressures. horizon: 1 is PMOLOC.
defaults:
  - pmoloc
  - _self_
_target_: pmoloc.config.builders.mpc.build_pmoloc_mpc  # what builds this section (pmoloc/config/builders/mpc.py)
name: pmoloc_mpc
horizon: 5                 # H, decision steps optimised (1 = the paper's one-step PMOLOC)
search: cem                # cem | mppi | shooting (the paper's M candidates, held over H)
samples: 64                # sequences per search iteration (cem, mppi)
iterations: 3              # search iterations (cem, mppi)
elites: 8                  # CEM: the best sequences each iteration refits to
init_std: 0.2              # first spread, normalised control units
min_std: 0.01              # CEM's smallest spread
temperature: 0.05          # MPPI: weights exp(-(J - min J) / temperature)
move_rate: null            # max |u_{h+1} - u_h| within a sequence, kPa per step (null: none)
move_penalty: 0.0          # weight of the squared normalised moves in J
propagation: mean          # mean | mm (moment matching through the GP) | particles
particles: 16              # trajectories per sequence (propagation: particles)
preview: true              # future reference values over the horizon (else hold the target)
input_uncertainty: false   # the measured state enters the first prediction as a Gaussian
input_noise_angle: null    # its variance, deg² (null: the GP's learned noise)
input_noise_pressure: null # kPa² (null: the GP's learned noise)
inducing: null             # mm: null = the exact GP; m = its FITC approximation on m fitted inducing inputs
                           # (pilco-matlab's gp1; 20: H = 10 in ~25 ms instead of ~2 s at N = 300)
