"""The library's builders: a config section and the actuator in, a controller or a plant out.

Each is a ``_target_`` of ``conf/controller/*.yaml`` or ``conf/plant/*.yaml``, called as
``builder(section, actuator)`` (:func:`pmoloc.config.targets.instantiate`); it validates its
section, naming the key of a bad value. One module per builder, and this package imports none of
them: a run's dependencies (:mod:`pmoloc.tracking.runcache`) are the modules its ``_target_``
reach, so a PMOLOC run does not depend on PILCO's code. The module a builder builds from is
imported when it is called, so importing the factory loads no torch; its ``lazy_imports`` name
that module for :func:`~pmoloc.config.targets.preload_target`.
"""

from pmoloc._moved import forward

#: where each builder lives (``pmoloc.config.builders.build_pmoloc`` forwards for one release)
MODULES = {
    "build_pmoloc": "pmoloc.config.builders.pmoloc",
    "build_pmoloc_mpc": "pmoloc.config.builders.mpc",
    "build_pilco": "pmoloc.config.builders.pilco",
    "build_sim": "pmoloc.config.builders.sim",
    "build_gp_surrogate": "pmoloc.config.builders.surrogate",
}

__getattr__ = forward(__name__, moved=MODULES)
