# Given step commands, e.g. reference=steps reference.values=[66.3,114.6,25.9]
_target_: pmoloc.references.Steps  # what builds this section (pmoloc/config/build.py)
name: steps
values: [30.0, 60.0, 90.0, 60.0, 30.0]
step_duration_s: 3.0
