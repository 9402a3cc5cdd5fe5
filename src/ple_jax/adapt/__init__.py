"""Preference inversion: adapt (z_w, z_l) per user with the planner frozen; its host runner (adapt_users,
plan_adapt), seed and hyper-parameter sweeps (sweep_adapt) and held-out selection (cross_validate)."""

from ple_jax.adapt.inversion import (OBJECTIVES, PRIORS, SPACES, AdaptData, Adapter, AdaptPlan, AdaptState, RowHyper, adapt_users, anchors_for, check_pairs,
                                     dataset_anchors, draw_prior, label_mean_ple, make_adapt, plan_adapt)
from ple_jax.adapt.select import CVResult, best_restarts, cross_validate, fold_of_pairs, label_loglik, pair_margins
from ple_jax.adapt.sweep import sweep_adapt

__all__ = ["OBJECTIVES", "PRIORS", "SPACES", "AdaptData", "Adapter", "AdaptPlan", "AdaptState", "RowHyper", "adapt_users", "anchors_for", "check_pairs",
           "dataset_anchors", "draw_prior", "label_mean_ple", "make_adapt", "plan_adapt", "CVResult", "cross_validate", "fold_of_pairs",
           "pair_margins", "sweep_adapt", "best_restarts", "label_loglik"]
