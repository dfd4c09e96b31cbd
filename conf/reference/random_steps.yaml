# The paper's reference: random step commands every 3 s; one command = one iteration.
_target_: pmoloc.references.RandomSteps  # what builds this section (pmoloc/config/build.py)
name: random_steps
num_steps: 10
step_duration_s: 3.0
low: ${actuator.x_min}
high: ${actuator.x_max}
seed: ${seed}
