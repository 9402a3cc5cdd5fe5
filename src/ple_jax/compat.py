"""Restores the jax functions that brax 0.14.2's trainers call and current jax no longer has.

    from ple_jax.compat import ensure_brax_compat
    ensure_brax_compat()                 # before brax.training.agents.{sac,ppo,apg}.train(...)
    make_policy, params, metrics = sac.train(env, ...)

What is missing, and why only that: `jax.device_put_replicated` was deprecated in jax 0.8.1 and removed
in 0.10.0 (it now raises AttributeError from jax's deprecation hook). brax 0.14.2 calls it in
`brax.training.pmap.bcast_local_devices` and to place the TrainingState in the SAC, PPO and APG
trainers, so `train()` fails before the first step. A scan of every `jax.<name>` that brax references
(e.g. `jax.device_put_sharded`, `jax.tree_map`, `jax.abstract_arrays`, `jax.linear_util`,
`jax.xla_computation`, all gone from jax 0.10) found no other removed name in brax's sources, and brax's
SAC and PPO train() run to completion with this one function restored (tests/test_compat.py runs SAC).
So exactly that function is restored, and only where it is missing; nothing else in jax is touched.

Semantics (jax 0.9's `device_put_replicated`): for every leaf x of the pytree, a jax.Array of shape
`(len(devices), *x.shape)` and x's dtype whose i-th slice along the new leading axis is a copy of x held
on `devices[i]`: a NamedSharding over a 1-D Mesh of `devices` (axis '_device_put_replicated') with the
leading axis split over it, the layout `jax.pmap` (jit + shard_map since jax 0.8) takes without a copy.
The shards are put on their devices one by one; no `[D, ...]` stack is materialised on a single device.
Leaves may be numpy arrays, jax arrays (typed PRNG keys included) or Python scalars. Like the original it
is asynchronous and raises ValueError for an empty or non-sequence `devices`.

`ensure_brax_compat` is idempotent, has no effect at import time, and returns the names it patched on
this call (empty when jax already provides them, e.g. on jax < 0.10 or after a first call).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

_AXIS = "_device_put_replicated"  # the mesh axis name jax used


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """Replicate pytree `x` onto `devices` along a new leading axis of size len(devices).

    Each leaf [*S] becomes a jax.Array [D, *S] (D = len(devices)) sharded over `devices`, slice i on
    devices[i]; equal to `jnp.stack([x] * D)` in value. See the module docstring.
    """
    if isinstance(devices, (str, bytes)) or not isinstance(devices, Sequence) or not devices:
        raise ValueError("`devices` argument to `device_put_replicated` must be a non-empty sequence.")
    devices = list(devices)
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), (_AXIS,)), jax.sharding.PartitionSpec(_AXIS))

    def replicate_leaf(leaf):
        leaf = leaf if isinstance(leaf, jax.Array) else np.asarray(leaf)
        shards = [jax.device_put(leaf[None], d) for d in devices]  # [1, *S] on each device
        return jax.make_array_from_single_device_arrays((len(devices), *leaf.shape), sharding, shards)

    return jax.tree_util.tree_map(replicate_leaf, x)


# name -> replacement, restored where `jax` lacks the name.
_RESTORED = {"device_put_replicated": device_put_replicated}


def ensure_brax_compat() -> tuple[str, ...]:
    """Install the jax functions brax's trainers need where jax lacks them; returns the names patched.

    Idempotent: a second call (or a jax that still has them) patches nothing and returns ().
    """
    patched = []
    for name, fn in _RESTORED.items():
        if not hasattr(jax, name):  # jax's deprecation __getattr__ raises AttributeError for removed names
            setattr(jax, name, fn)
            patched.append(name)
    return tuple(patched)
