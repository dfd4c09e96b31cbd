# Actuator C: soft bellow without a strain-limiting layer (Shore A 20).
name: C
description: soft bellow, no strain layer
u_min: 0.0
u_max: 100.0
x_min: 0.0
x_max: 160.0
tuning:            # tuned on sim C, seeds 0-2 (error_gain 0.05 failed to converge on one seed)
  sigma_c: 0.1
  error_gain: 0.1
  num_candidates: 100
  num_init_samples: 100
physics:
  p_max: 100.0
  p0: 3.0
  theta_max: 175.0
  curve: -1.0
  hysteresis_thresholds: [3.0, 7.0, 14.0]
  hysteresis_weights: [0.12, 0.12, 0.12]
  tau_valve: 0.03
  tau_mech: 0.06
  creep_fraction: 0.08
  tau_creep: 1.5
  angle_noise: 0.3
  pressure_noise: 0.3
