"""Vectorised receding-horizon evaluation in MJX."""

from ple_jax.evaluate.rollout import PlanFn, Rollout, make_rollout, ple_plan_fn, unadapted_weights

__all__ = ["PlanFn", "Rollout", "make_rollout", "ple_plan_fn", "unadapted_weights"]
