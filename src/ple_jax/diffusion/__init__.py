"""Diffusion: cosine schedule, ε-loss with inpainting, DDPM/DDIM sampling with PLE guidance, and plans for
many users in few compiled calls (plans.py: sample_users, sweep_sample)."""

from ple_jax.diffusion.losses import denoising_error, draw_noise, inpaint
from ple_jax.diffusion.plans import sample_users, sweep_sample
from ple_jax.diffusion.sampling import combine_guidance, null_eps, ple_guided_eps, sample
from ple_jax.diffusion.schedule import Schedule, cosine_schedule

__all__ = [
    "denoising_error",
    "draw_noise",
    "inpaint",
    "sample_users",
    "sweep_sample",
    "combine_guidance",
    "null_eps",
    "ple_guided_eps",
    "sample",
    "Schedule",
    "cosine_schedule",
]
