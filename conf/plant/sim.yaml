# The physical simulator (docs/plants.md).
_target_: pmoloc.config.builders.sim.build_sim  # what builds this section (pmoloc/config/builders/sim.py)
name: sim
unit: null             # fabrication unit: null = nominal design, 0, 1, 2, ... = seeded draws
block_angle: null      # deg; e.g. 30 for Fig. 8's blocked actuator
block_stiffness: 1.0   # contact stiffness relative to the actuator's
seed: ${seed}          # sensor noise
dt: 0.1                # control period, s (10 Hz)
