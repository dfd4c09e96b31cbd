"""Controllers: PMOLOC (the paper's method) and the baselines PILCO and ILMPC.

Each is built from its config's ``_target_`` (``conf/controller/*.yaml``,
:mod:`pmoloc.config.targets`), which imports its module only then: importing this package
imports no controller (PILCO's torch-heavy modules load for PILCO runs only). What they share
is in :mod:`pmoloc.controllers.common`. A controller of your own needs no entry here: any
importable class with the :class:`pmoloc.types.Controller` methods (README, "Adding a
controller").
"""
