"""A toy offline dataset with planted styles, for tests and CPU benchmarks.

Point mass in the plane: state s = (x, y, v_x, v_y) [4], action a = acceleration [2]. Each episode
follows one of `n_styles` headings (style j moves along angle 2πj / n_styles) with noise, so the
style of an episode is visible in every segment of it and in τ_full. A user who prefers style j
labels pairs (style j segment ≻ other style segment): preference inversion has a known answer.
"""

from __future__ import annotations

import numpy as np

from ple_jax.data.episodes import from_arrays


def style_episodes(n_episodes: int = 64, length: int = 48, n_styles: int = 2, seed: int = 0, dt: float = 0.1):
    """-> (Episodes [E, L, 4] / [E, L, 2], style [E] int). Deterministic in seed."""
    rng = np.random.default_rng(seed)
    style = np.arange(n_episodes) % n_styles
    angle = 2 * np.pi * style / n_styles
    target = np.stack([np.cos(angle), np.sin(angle)], -1)  # [E, 2] preferred velocity
    obs = np.zeros((n_episodes, length, 4), np.float32)
    act = np.zeros((n_episodes, length, 2), np.float32)
    s = np.concatenate([rng.normal(0, 0.1, (n_episodes, 2)), np.zeros((n_episodes, 2))], -1)
    for t in range(length):
        obs[:, t] = s
        a = 2.0 * (target - s[:, 2:]) + rng.normal(0, 0.3, (n_episodes, 2))
        act[:, t] = a
        vel = s[:, 2:] + dt * a
        s = np.concatenate([s[:, :2] + dt * vel, vel], -1)
    lengths = rng.integers(length // 2, length + 1, n_episodes)
    return from_arrays(obs, act, lengths=lengths), style
