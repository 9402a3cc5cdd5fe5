"""ple_jax: preference latent embeddings for diffusion planners, in pure JAX.

Stages (module of each):
  data/      offline episodes, normalisers, preference labels, simulated users
  models/    temporal U-Net, PLE encoder f, inverse dynamics
  diffusion/ schedule, ε-loss with context dropout, DDPM/DDIM sampling with PLE guidance
  pretrain/  make_pretrain: reward-free pretraining with checkpoints and exact resume
  adapt/     make_adapt: preference inversion of (z_w, z_l) for many users in one call
  envs/      MJX locomotion tasks equal to gymnasium v5
  evaluate/  vectorised receding-horizon rollouts
"""

__version__ = "0.1.0"
