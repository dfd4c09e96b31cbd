# ILMPC, the authors' earlier iterative-learning MPC (Fig. 9c's baseline, docs/baselines.md).
# A documented RECONSTRUCTION (its paper is not available): see pmoloc/controllers/ilmpc.py.
# Paper values: learning_gain, feedforward_gain; docs/baselines.md: delay, horizon, control_horizon.
# Everything else is a reconstruction choice.
_target_: pmoloc.controllers.ilmpc.build_ilmpc  # what builds this section (pmoloc/config/targets.py)
name: ilmpc
learning_gain: 0.1       # γ, ILC learning step size (paper)
feedforward_gain: 10.0   # K_ff, kPa per degree of φ (paper)
delay: 1                 # δ, samples from u(k) to the error e(k+δ) that updates φ(k)
horizon: 10              # Np, predicted steps
control_horizon: 3       # Nc, free moves
tracking_weight: 1.0     # weight of the normalised angle error (angle / angle range)
du_weight: 1.0           # weight of the normalised feedback move (kPa / input range)
du_max: null             # rate bound |Δu|, kPa per step; null = the input range (never binds alone)
offset_gain: 1.0         # α in d ← d + α (θ_meas − θ_pred), in (0, 1]
fit_data: all            # all (refit the ARX model every iteration) | initial (first data only)
memory: step             # step (φ per degree of step) | time (φ in deg, literal law)
min_step: 5.0            # deg; smaller steps are not learned from (memory: step)
resolution: 1.0          # valve resolution, kPa
seed: ${seed}            # unused: the controller is deterministic
