_target_: my_controllers.Mine   # the class (or function) that builds the controller
name: mine                      # logged, and used in run names
gain: 0.5                       # kPa per degree of error
integral_gain: 2.0              # kPa per degree-second
