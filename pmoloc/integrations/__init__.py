"""The edges to other tools: Hydra sweep callbacks and launchers, Optuna tuning and the
Gymnasium environment. Nothing in the layers below imports from here."""
