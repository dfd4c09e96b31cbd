"""From a composed config to the objects of a run: the experiment (:mod:`pmoloc.config.build`),
each section's ``_target_`` (:mod:`~pmoloc.config.targets`), the library's builders
(:mod:`~pmoloc.config.builders`), the key checks (:mod:`~pmoloc.config.checks`) and the smoke
shrinking (:mod:`~pmoloc.config.smoke`)."""
