"""``smoke=true``: shrink a run for tests and quick looks, keeping every code path."""

from __future__ import annotations

from typing import Any

SMOKE_NUM_STEPS = 3
SMOKE_INIT_SAMPLES = 40


def apply_smoke(cfg: dict[str, Any]) -> dict[str, Any]:
    """Shrink a resolved config in place (and return it): at most 3 reference segments
    (steps of 2 s; one step, sine and ramp for ``varying``), 40 initial samples, a short
    first hyperparameter fit."""
    ref = cfg.get("reference", {})
    if "num_steps" in ref:
        ref["num_steps"] = min(int(ref["num_steps"]), SMOKE_NUM_STEPS)
    if "step_duration_s" in ref:
        ref["step_duration_s"] = min(float(ref["step_duration_s"]), 2.0)
    if "values" in ref:
        ref["values"] = list(ref["values"])[:SMOKE_NUM_STEPS]
    if "num_sines" in ref or "num_ramps" in ref:  # varying: one segment of each kind
        for key in ("num_steps", "num_sines", "num_ramps"):
            if key in ref:
                ref[key] = min(int(ref[key]), 1)
    loop = cfg.get("loop", {})
    if "num_init_samples" in loop:
        loop["num_init_samples"] = min(int(loop["num_init_samples"]), SMOKE_INIT_SAMPLES)
    model = cfg.get("controller", {}).get("model")
    if isinstance(model, dict) and "first_iters" in model:
        model["first_iters"] = min(int(model["first_iters"]), 20)
    return cfg
