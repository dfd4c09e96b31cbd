"""What a run leaves behind: the MLflow run and its files (:mod:`pmoloc.tracking.tracker`),
the store (:mod:`pmoloc.tracking.store`), provenance tags, output paths and the run cache.

Importing this package imports neither MLflow nor torch.
"""

from pmoloc._moved import forward

# ``from pmoloc.tracking import RunTracker`` named the module this package replaced
__getattr__ = forward(__name__, "pmoloc.tracking.tracker")
