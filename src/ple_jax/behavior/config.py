"""SAC settings for behaviour policies, and the network shape a snapshot needs to be rebuilt.

Every field is static (pytree_node=False): these configs size the programs of `sac.SACProgram` (brax
`sac.train`'s algorithm) as Python numbers, so nothing here is traced and a sweep is a loop over configs.
"""

from __future__ import annotations

from flax import struct

from ple_jax.errors import require


@struct.dataclass
class PolicyNetwork:
    """What rebuilds brax's SAC policy around a snapshot's params (written into every index.json).

    obs_size O and action_size A of the env; hidden layer sizes of brax's tanh-normal policy MLP;
    whether observations pass through brax's running-statistics normaliser.
    """

    obs_size: int = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)
    hidden_layer_sizes: tuple[int, ...] = struct.field(pytree_node=False, default=(256, 256))
    normalize_observations: bool = struct.field(pytree_node=False, default=True)

    def to_json(self) -> dict:
        return {
            "obs_size": self.obs_size,
            "action_size": self.action_size,
            "hidden_layer_sizes": list(self.hidden_layer_sizes),
            "normalize_observations": self.normalize_observations,
            "distribution": "tanh_normal",
        }

    @classmethod
    def from_json(cls, doc: dict) -> "PolicyNetwork":
        require(doc.get("distribution", "tanh_normal") == "tanh_normal", f"unsupported policy distribution {doc.get('distribution')!r}")
        return cls(
            obs_size=int(doc["obs_size"]),
            action_size=int(doc["action_size"]),
            hidden_layer_sizes=tuple(int(h) for h in doc["hidden_layer_sizes"]),
            normalize_observations=bool(doc["normalize_observations"]),
        )


@struct.dataclass
class SACConfig:
    """brax `sac.train` arguments (same names and meaning; SACProgram runs them) plus how snapshots are taken.

    num_evals: brax evaluates (and we snapshot) num_evals - 1 times, evenly spaced over num_timesteps,
    plus once before training (recorded in the curve, not snapshotted: brax saves no params there).
    num_eval_envs: episodes per evaluation (one each, up to episode_length steps).
    deterministic_eval: evaluate the tanh of the mean action (rlkit's eval policy) rather than a sample.
    fresh_resets: training envs draw a new initial state per episode (FreshAutoResetWrapper) instead of
    brax's AutoResetWrapper, which returns every env slot to its first state; evaluation
    (rollout.make_episode_returns) always counts each slot's first episode from a fresh initial state.
    max_wall_s: stop after the last evaluation whose next epoch would end past this many seconds of
    training (None: run all num_timesteps); snapshots and the training state are kept, and
    `train_behavior(..., resume=True)` continues. The one field a resume may change.
    medium_fraction: the 'medium' snapshot is the one before the best whose eval return is closest to
    medium_fraction * best return (D4RL: medium ≈ 1/3 of expert).
    """

    num_timesteps: int = struct.field(pytree_node=False, default=2_000_000)
    num_evals: int = struct.field(pytree_node=False, default=21)
    num_envs: int = struct.field(pytree_node=False, default=128)
    num_eval_envs: int = struct.field(pytree_node=False, default=128)
    batch_size: int = struct.field(pytree_node=False, default=512)
    grad_updates_per_step: int = struct.field(pytree_node=False, default=64)
    learning_rate: float = struct.field(pytree_node=False, default=6e-4)
    discounting: float = struct.field(pytree_node=False, default=0.997)
    reward_scaling: float = struct.field(pytree_node=False, default=30.0)
    tau: float = struct.field(pytree_node=False, default=0.005)
    min_replay_size: int = struct.field(pytree_node=False, default=8192)
    max_replay_size: int = struct.field(pytree_node=False, default=1_048_576)
    episode_length: int = struct.field(pytree_node=False, default=1000)
    hidden_layer_sizes: tuple[int, ...] = struct.field(pytree_node=False, default=(256, 256))
    normalize_observations: bool = struct.field(pytree_node=False, default=True)
    deterministic_eval: bool = struct.field(pytree_node=False, default=True)
    fresh_resets: bool = struct.field(pytree_node=False, default=True)
    max_wall_s: float | None = struct.field(pytree_node=False, default=None)
    medium_fraction: float = struct.field(pytree_node=False, default=1.0 / 3.0)
    seed: int = struct.field(pytree_node=False, default=0)

    def validate(self) -> "SACConfig":
        require(self.num_evals >= 2, f"sac.num_evals must be >= 2 (one snapshot per evaluation after the first), got {self.num_evals}")
        require(self.min_replay_size < self.num_timesteps, "sac.min_replay_size must be < num_timesteps (brax trains nothing otherwise)")
        require(self.num_envs > 0 and self.num_eval_envs > 0 and self.batch_size > 0, "sac: num_envs, num_eval_envs, batch_size must be > 0")
        require(self.grad_updates_per_step > 0 and self.episode_length > 0, "sac: grad_updates_per_step, episode_length must be > 0")
        require(0.0 < self.medium_fraction < 1.0, f"sac.medium_fraction must be in (0, 1), got {self.medium_fraction}")
        require(self.max_wall_s is None or self.max_wall_s > 0, f"sac.max_wall_s must be > 0 or None, got {self.max_wall_s}")
        return self

    def brax_kwargs(self) -> dict:
        """The keyword arguments of brax's `sac.train` this config sets."""
        names = ("num_timesteps", "num_evals", "num_envs", "num_eval_envs", "batch_size", "grad_updates_per_step",
                 "learning_rate", "discounting", "reward_scaling", "tau", "min_replay_size", "max_replay_size",
                 "episode_length", "normalize_observations", "deterministic_eval", "seed")
        return {n: getattr(self, n) for n in names}

    def to_json(self) -> dict:
        doc = {n: getattr(self, n) for n in self.__dataclass_fields__}
        doc["hidden_layer_sizes"] = list(self.hidden_layer_sizes)
        return doc


# SACConfig()'s defaults are Brax's training-notebook SAC recipe for hopper: 128 envs, batch 512, 64 gradient
# updates per env step, lr 6e-4, γ 0.997, reward scaling 30, replay 2^20, prefill 8192. On an H200 it reached
# return 2554 after 0.74 M env steps and 2811 after 1.46 M. A task's own changes to it are its `behavior`
# overrides (ple_jax.tasks: `SACConfig(**get_task(name).behavior)`); walker2d and halfcheetah have none yet.
