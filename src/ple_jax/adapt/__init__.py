"""Preference inversion: adapt (z_w, z_l) per user with the planner frozen."""

from ple_jax.adapt.inversion import AdaptData, Adapter, AdaptState, adapt_users, check_pairs, draw_prior, make_adapt

__all__ = ["AdaptData", "Adapter", "AdaptState", "adapt_users", "check_pairs", "draw_prior", "make_adapt"]
