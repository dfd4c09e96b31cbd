# Actuator A: semi-cylindrical, fibre-reinforced, steel strain-limiting layer (Shore A 30).
name: A
description: semi-cylindrical, fibre-reinforced, steel strain layer
u_min: 0.0      # kPa (u_lb)
u_max: 120.0    # kPa (u_ub)
x_min: 0.0      # deg (x_lb)
x_max: 130.0    # deg (x_ub)
# Controller defaults tuned for this actuator (Table I); controller configs interpolate them.
tuning:
  sigma_c: 0.1
  error_gain: 0.1
  num_candidates: 120      # every feasible pressure at 1 kPa resolution
  num_init_samples: 120
# The simulator's physics (docs/plants.md), used by plant=sim.
physics:
  p_max: 120.0
  p0: 8.0
  theta_max: 130.0
  curve: -0.8
  hysteresis_thresholds: [4.0, 10.0, 20.0]
  hysteresis_weights: [0.10, 0.10, 0.10]
  tau_valve: 0.03
  tau_mech: 0.04
  creep_fraction: 0.06
  tau_creep: 1.0
  angle_noise: 0.25
  pressure_noise: 0.3
