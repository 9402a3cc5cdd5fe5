"""Analyses of trained planners (the paper's latent-space figure: latent.py)."""
