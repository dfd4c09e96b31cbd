# Actuator B: bellow (PneuNet-like) with a steel strain-limiting layer (Shore A 60).
name: B
description: bellow (PneuNet-like), steel strain layer
u_min: 0.0
u_max: 150.0
x_min: 0.0
x_max: 160.0
tuning:            # tuned on sim B, seeds 0-2, over sigma_c, error_gain in {0.05, 0.1, 0.2}
  sigma_c: 0.1
  error_gain: 0.05
  num_candidates: 150
  num_init_samples: 150
physics:
  p_max: 150.0
  p0: 20.0
  theta_max: 170.0
  curve: 0.3
  hysteresis_thresholds: [4.0, 10.0, 20.0]
  hysteresis_weights: [0.06, 0.05, 0.05]
  tau_valve: 0.03
  tau_mech: 0.03
  creep_fraction: 0.04
  tau_creep: 0.8
  angle_noise: 0.25
  pressure_noise: 0.3
