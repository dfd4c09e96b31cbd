"""From a composed config to the objects of a run: the factory (:mod:`pmoloc.config.build`,
one builder per ``_target_``) and the smoke shrinking (:mod:`pmoloc.config.smoke`)."""
