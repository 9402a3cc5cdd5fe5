"""The planner network: U-Net ε_θ, PLE encoder f and (states variant) inverse dynamics, as pure
functions of one params pytree {'unet', 'encoder', 'inverse'}.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ple_jax.config import ModelConfig
from ple_jax.models.encoder import PLEEncoder, lift_features
from ple_jax.models.inverse_dynamics import InverseDynamics
from ple_jax.models.unet import TemporalUnet
from ple_jax.types import Array, Params, PRNGKey


@dataclasses.dataclass(frozen=True)
class Planner:
    cfg: ModelConfig

    @property
    def unet(self) -> TemporalUnet:
        return TemporalUnet(self.cfg)

    @property
    def encoder(self) -> PLEEncoder:
        return PLEEncoder(self.cfg.d_e, self.cfg.context_dim)

    @property
    def inverse_dynamics(self) -> InverseDynamics:
        return InverseDynamics(self.cfg.act_dim, self.cfg.inv_hidden)

    def init(self, key: PRNGKey) -> Params:
        """Fresh parameters (jitted: eager Flax init dispatches op by op and is slow on CPU)."""
        return jax.jit(self._init)(key)

    def _init(self, key: PRNGKey) -> Params:
        cfg = self.cfg
        k_u, k_e, k_i = jax.random.split(key, 3)
        x = jnp.zeros((1, cfg.horizon, cfg.transition_dim))
        ctx = jnp.zeros((1, cfg.d_e))
        params = {
            "unet": self.unet.init(k_u, x, jnp.zeros((1,), jnp.int32), ctx, jnp.ones((1,), bool))["params"],
            "encoder": self.encoder.init(k_e, jnp.zeros((1, 2, cfg.context_dim)), jnp.ones((1, 2), bool))["params"],
        }
        if cfg.variant == "states":
            s = jnp.zeros((1, cfg.obs_dim))
            params["inverse"] = self.inverse_dynamics.init(k_i, s, s)["params"]
        return params

    def eps(self, params: Params, x: Array, k: Array, context: Array, use_context: Array) -> Array:
        """x [B, H, D], k [B], context [B, d_e], use_context [B] -> ε̂ [B, H, D]."""
        return self.unet.apply({"params": params["unet"]}, x, k, context, use_context)

    def encode(self, params: Params, tau_full: Array, keep: Array) -> Array:
        """τ_full [B, L, S+A] (normalised), keep [B, L] -> z [B, d_e]."""
        return self.encoder.apply({"params": params["encoder"]}, lift_features(tau_full, self.cfg.encoder_features), keep)

    def encode_pooled(self, params: Params, pooled: Array) -> Array:
        """pooled τ_full features [B, context_dim] (the mean of lift_features over the kept steps) -> z [B, d_e]."""
        return self.encoder.apply({"params": params["encoder"]}, pooled, method=PLEEncoder.from_pooled)

    def actions(self, params: Params, plan: Array) -> Array:
        """plan [B, H, D] (normalised) -> first action [B, A] (normalised)."""
        s = self.cfg.obs_dim
        if self.cfg.variant == "joint":
            return plan[:, 0, s:]
        return self.inverse_dynamics.apply({"params": params["inverse"]}, plan[:, 0, :s], plan[:, 1, :s])

    def inverse(self, params: Params, s: Array, s_next: Array) -> Array:
        return self.inverse_dynamics.apply({"params": params["inverse"]}, s, s_next)


def count_params(params: Params) -> int:
    return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))
