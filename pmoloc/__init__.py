"""PMOLOC: probabilistic model-based online learning optimal control of soft pneumatic actuators."""

__version__ = "0.1.0"
