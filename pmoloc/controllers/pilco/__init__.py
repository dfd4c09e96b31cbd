"""PILCO, the model-based policy-search baseline at pilco-matlab's settings: the controller
(:mod:`~pmoloc.controllers.pilco.controller`) and its value's gradient
(:mod:`~pmoloc.controllers.pilco.value`). The moment matching is a model operation,
:mod:`pmoloc.models.moments`.
"""

from pmoloc._moved import forward

# ``_target_: pmoloc.controllers.pilco.build_pilco`` named the module this package replaced
__getattr__ = forward(
    __name__,
    "pmoloc.controllers.pilco.controller",
    moved={"build_pilco": "pmoloc.config.builders.pilco"},
)
