# Fig. 7: steps of varying length and amplitude, sines, ramps (one segment = one iteration).
_target_: pmoloc.references.Varying  # what builds this section (pmoloc/config/build.py)
name: varying
low: ${actuator.x_min}
high: ${actuator.x_max}
seed: ${seed}
num_steps: 4
num_sines: 3
num_ramps: 3
