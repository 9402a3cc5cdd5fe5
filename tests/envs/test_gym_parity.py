"""MJX envs against gymnasium's own CPU envs (Hopper-v5, Walker2d-v5, HalfCheetah-v5).

One jitted, vmapped MJX call per task covers everything, because compiling an MJX step on a 2-core CPU
costs 10-30 s and a second program would double that. The call runs B env slots for T steps through
`FreshAutoResetWrapper` + `step_transition`:

- teacher-forced slots: before every step the slot's (qpos, qvel) is overwritten with gymnasium's state
  of a ≥300-step random-action run (reset when it terminates), then one MJX step with gymnasium's
  action; next obs, reward, terminated flag and info terms are compared to gymnasium's step.
- free-running slots: start at gymnasium's reset state and apply the same actions (Hopper, Walker2d:
  random actions, compared step by step until gymnasium terminates) or the same deterministic policy
  (HalfCheetah, chaotic: compared by mean return over 200-step episodes). After their episode ends the
  wrapper resets them, which the reset tests read.

Precision (float32 MJX vs float64 gymnasium) measured with these seeds is stated next to each assert.
"""

from __future__ import annotations

import dataclasses

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.envs import FreshAutoResetWrapper, make_env, observation, step_transition


@dataclasses.dataclass(frozen=True)
class Setup:
    gym_id: str
    tf_slots: int  # teacher-forced slots; tf_slots * steps >= 300 gymnasium transitions
    free_slots: int
    steps: int  # T
    episode_length: int
    policy: str  # open-loop actions of the free slots: "random" or "sine" (a fixed gait)
    free_amplitude: float = 1.0  # random free-slot actions ~ U(-amplitude, amplitude)


SETUPS = {
    # Free slots use small random actions (±0.2) so that episodes last ~30-150 steps before they fall.
    "hopper": Setup("Hopper-v5", tf_slots=2, free_slots=6, steps=150, episode_length=1000, policy="random", free_amplitude=0.2),
    "walker2d": Setup("Walker2d-v5", tf_slots=2, free_slots=6, steps=150, episode_length=1000, policy="random", free_amplitude=0.2),
    "halfcheetah": Setup("HalfCheetah-v5", tf_slots=2, free_slots=8, steps=250, episode_length=200, policy="sine"),
}


@dataclasses.dataclass
class GymRun:
    """One gymnasium trajectory of up to T steps from (qpos0, qvel0)."""

    qpos: np.ndarray  # [L, nq] state each action was taken in
    qvel: np.ndarray  # [L, nv]
    action: np.ndarray  # [L, A]
    next_obs: np.ndarray  # [L, O]
    next_qpos: np.ndarray  # [L, nq]
    next_qvel: np.ndarray  # [L, nv]
    reward: np.ndarray  # [L]
    terminated: np.ndarray  # [L] bool
    info: dict[str, np.ndarray]  # [L] each


# A fixed sinusoidal HalfCheetah gait, a_j(t) = 0.5 sin(0.9 t + phase_j), found by a small random
# search in gymnasium: return 257 ± 14 (mean ± std over 16 reset seeds) over 200 steps.
GAIT_PHASES = np.array([3.92, 4.88, 3.85, 5.76, 0.25, 3.32])


def _gait(steps: int) -> np.ndarray:
    """[T, 6] actions of the sinusoidal gait."""
    return 0.5 * np.sin(0.9 * np.arange(steps)[:, None] + GAIT_PHASES[None, :])


def _gym_steps(env, n_steps, act, reset_seed=None, stop_on_end=True) -> GymRun:
    """Step `env` n_steps times with act(t, obs); optionally stop at termination, else reset and go on."""
    u = env.unwrapped
    rec = {k: [] for k in ("qpos", "qvel", "action", "next_obs", "next_qpos", "next_qvel", "reward", "terminated")}
    infos = []
    obs, _ = env.reset(seed=reset_seed)
    for t in range(n_steps):
        rec["qpos"].append(u.data.qpos.copy())
        rec["qvel"].append(u.data.qvel.copy())
        a = act(t, obs)
        obs, reward, terminated, truncated, info = env.step(a)
        rec["action"].append(a)
        rec["next_obs"].append(obs)
        rec["next_qpos"].append(u.data.qpos.copy())
        rec["next_qvel"].append(u.data.qvel.copy())
        rec["reward"].append(reward)
        rec["terminated"].append(terminated)
        infos.append(info)
        if terminated or truncated:
            if stop_on_end:
                break
            obs, _ = env.reset()
    info = {k: np.asarray([i[k] for i in infos]) for k in infos[0]}
    return GymRun(**{k: np.asarray(v) for k, v in rec.items()}, info=info)


@dataclasses.dataclass
class Parity:
    name: str
    setup: Setup
    env: object
    tf: GymRun  # the teacher-forced gymnasium run, [N] with N = tf_slots * T
    free: list[GymRun]  # one per free slot
    gym_returns: np.ndarray  # [free_slots] undiscounted return of each gymnasium episode
    out: dict  # MJX outputs, numpy, [B, T, ...]


def _build(name: str) -> Parity:
    setup = SETUPS[name]
    env = make_env(name)
    wrapped = FreshAutoResetWrapper(env, setup.episode_length)
    gym_env = gymnasium.make(setup.gym_id)
    T, A = setup.steps, env.action_size
    rng = np.random.default_rng(0)

    n_tf = setup.tf_slots * T
    tf_actions = rng.uniform(-1.0, 1.0, (n_tf, A))
    tf = _gym_steps(gym_env, n_tf, lambda t, obs: tf_actions[t], reset_seed=0, stop_on_end=False)

    if setup.policy == "sine":
        free_u = np.broadcast_to(_gait(T), (setup.free_slots, T, A))
        n_free_steps = setup.episode_length
    else:
        free_u = rng.uniform(-setup.free_amplitude, setup.free_amplitude, (setup.free_slots, T, A))
        n_free_steps = T
    free = []
    for e in range(setup.free_slots):
        free.append(_gym_steps(gym_env, n_free_steps, lambda t, obs, e=e: free_u[e, t], reset_seed=1000 + e))
    gym_env.close()

    # Slot inputs, [B, ...]: teacher-forced slots first, then free-running ones.
    def tf_chunk(x):
        return x.reshape(setup.tf_slots, T, *x.shape[1:])

    qpos0 = np.concatenate([tf_chunk(tf.qpos)[:, 0], np.stack([r.qpos[0] for r in free])])
    qvel0 = np.concatenate([tf_chunk(tf.qvel)[:, 0], np.stack([r.qvel[0] for r in free])])
    u = np.concatenate([tf_chunk(tf_actions), free_u])
    force = np.concatenate([np.ones((setup.tf_slots, T), bool), np.zeros((setup.free_slots, T), bool)])
    force_qpos = np.concatenate([tf_chunk(tf.qpos), np.zeros((setup.free_slots, T, tf.qpos.shape[1]))])
    force_qvel = np.concatenate([tf_chunk(tf.qvel), np.zeros((setup.free_slots, T, tf.qvel.shape[1]))])
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(42), i))(jnp.arange(len(qpos0)))

    def rollout(qpos0, qvel0, key, u, force, force_qpos, force_qvel):
        """One slot: [nq], [nv], key, [T, A], [T], [T, nq], [T, nv] -> outputs [T, ...]."""
        state = wrapped.begin(env.reset_to(qpos0, qvel0), key)

        def body(state, xs):
            u_t, f, fq, fv = xs
            data = state.pipeline_state
            carried = (data.qpos, data.qvel)  # MJX's own state after the previous step (or a reset)
            data = data.replace(qpos=jnp.where(f, fq, data.qpos), qvel=jnp.where(f, fv, data.qvel))
            state = state.replace(pipeline_state=data, obs=observation(env.task, data.qpos, data.qvel))
            state, tr = step_transition(wrapped, state, u_t)
            return state, (tr, state.metrics, state.info["episode"], carried)

        _, (tr, metrics, episode, carried) = jax.lax.scan(body, state, (u, force, force_qpos, force_qvel))
        return {"tr": tr, "metrics": metrics, "episode": episode, "carried_qpos": carried[0], "carried_qvel": carried[1]}

    f32 = lambda x: jnp.asarray(x, jnp.float32)
    out = jax.jit(jax.vmap(rollout))(
        f32(qpos0), f32(qvel0), keys, f32(u), jnp.asarray(force), f32(force_qpos), f32(force_qvel)
    )
    out = jax.tree.map(np.asarray, out)
    returns = np.array([r.reward.sum() for r in free])
    return Parity(name, setup, env, tf, free, returns, out)


@pytest.fixture(scope="module", params=sorted(SETUPS))
def parity(request) -> Parity:
    return _build(request.param)


def _tf_out(p: Parity, key: str) -> np.ndarray:
    """MJX teacher-forced outputs flattened to [N, ...] in gymnasium's step order."""
    if key in p.out["tr"]._fields:
        x = p.out["tr"]._asdict()[key]
    else:
        x = p.out[key] if key in p.out else p.out["metrics"][key]
    return x[: p.setup.tf_slots].reshape(-1, *x.shape[2:])


def _tf_next_state(p: Parity) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MJX (qpos, qvel) right after teacher-forced step i, [M, nq], [M, nv], and the indices i [M].

    Read from the next step's carried state before it is overwritten, so steps that ended an episode
    (reset) and the last step of each slot are left out.
    """
    T = p.setup.steps
    i = np.arange(p.setup.tf_slots * T)
    ended = _tf_out(p, "terminated") | _tf_out(p, "truncated")
    keep = (i % T != T - 1) & ~ended
    return _tf_out(p, "carried_qpos")[i[keep] + 1], _tf_out(p, "carried_qvel")[i[keep] + 1], i[keep]


# Teacher-forced maxima measured here (float32 MJX vs float64 gymnasium, 300-500 steps, CPU):
#   hopper       qpos 2.0e-7  qvel 6.6e-6  obs 6.6e-6  reward 4.4e-6  x_position 3.4e-8
#   walker2d     qpos 6.4e-7  qvel 1.3e-4  obs 1.2e-4  reward 4.9e-6  x_position 3.6e-8
#   halfcheetah  qpos 6.3e-6  qvel 3.2e-4  obs 3.2e-4  reward 1.5e-5  x_position 7.7e-7
# (obs holds qpos[1:] and qvel, clipped to ±10 for hopper/walker2d.) Bounds leave ~3-10x headroom for
# other CPUs' rounding.
TF_TOL = {
    "hopper": dict(qpos=1e-5, qvel=5e-5, obs=5e-5, reward=1e-4, x=1e-5),
    "walker2d": dict(qpos=1e-5, qvel=1e-3, obs=1e-3, reward=1e-4, x=1e-5),
    "halfcheetah": dict(qpos=2e-5, qvel=2e-3, obs=2e-3, reward=1e-4, x=1e-5),
}
# Free-running until gymnasium terminates (episodes of 27-100 steps for hopper, 24-61 for walker2d),
# measured: hopper qpos 1.2e-6 / obs 1.2e-5, walker2d qpos 1.1e-5 / obs 1.9e-4. HalfCheetah: obs within 1.2e-4 over the first 5 steps, then chaos (up to ~1 by
# step 50); return over 8 episodes of 200 steps 257.8 ± 10.9 (gymnasium) vs 257.7 ± 9.6 (MJX), each
# episode within 3.3.
FREE_TOL = {"hopper": dict(qpos=1e-5, obs=2e-4), "walker2d": dict(qpos=1e-4, obs=2e-3)}


def test_teacher_forced_step_matches_gymnasium(parity: Parity):
    p, tol = parity, TF_TOL[parity.name]
    assert len(p.tf.reward) >= 300
    # The MJX step started exactly from gymnasium's state (up to float32 rounding).
    np.testing.assert_allclose(_tf_out(p, "qpos"), p.tf.qpos, atol=1e-6 * (1 + np.abs(p.tf.qpos)).max())
    d_obs = np.abs(_tf_out(p, "next_obs") - p.tf.next_obs)
    d_rew = np.abs(_tf_out(p, "reward") - p.tf.reward)
    d_x = np.abs(_tf_out(p, "x_position") - p.tf.info["x_position"])
    next_q, next_v, idx = _tf_next_state(p)
    d_q = np.abs(next_q - p.tf.next_qpos[idx])
    d_v = np.abs(next_v - p.tf.next_qvel[idx])
    print(f"{p.name} teacher-forced: qpos {d_q.max():.2e} qvel {d_v.max():.2e} (|qvel| <= "
          f"{np.abs(p.tf.next_qvel).max():.0f}, {len(idx)} steps) obs {d_obs.max():.2e} reward {d_rew.max():.2e} x {d_x.max():.2e}")
    assert len(idx) > 0.9 * len(p.tf.reward) - p.setup.tf_slots
    assert d_q.max() < tol["qpos"]
    assert d_v.max() < tol["qvel"]
    assert d_obs.max() < tol["obs"]
    assert d_rew.max() < tol["reward"]
    assert d_x.max() < tol["x"]
    np.testing.assert_array_equal(_tf_out(p, "terminated"), p.tf.terminated)
    for key in ("x_velocity", "reward_forward", "reward_ctrl", "reward_survive", "z_distance_from_origin"):
        if key in p.tf.info:
            np.testing.assert_allclose(_tf_out(p, key), p.tf.info[key], atol=2 * tol["reward"], err_msg=key)
        else:
            assert key not in p.out["metrics"]
    assert p.tf.terminated.any() == (p.name != "halfcheetah")  # the run crossed episode ends


def test_free_running_matches_gymnasium(parity: Parity):
    p = parity
    B0 = p.setup.tf_slots
    if p.setup.policy == "random":
        worst_q, worst_obs = 0.0, 0.0
        for e, run in enumerate(p.free):
            L = len(run.reward)
            tr = jax.tree.map(lambda x: x[B0 + e, :L], p.out["tr"])
            worst_q = max(worst_q, np.abs(tr.qpos - run.qpos).max())
            worst_obs = max(worst_obs, np.abs(tr.next_obs - run.next_obs).max())
            np.testing.assert_array_equal(tr.terminated, run.terminated)  # same termination step
            np.testing.assert_allclose(tr.reward, run.reward, atol=1e-3)
        lengths = [len(run.reward) for run in p.free]
        print(f"{p.name} free-running until termination ({lengths} steps): qpos {worst_q:.2e} obs {worst_obs:.2e}")
        assert worst_q < FREE_TOL[p.name]["qpos"]
        assert worst_obs < FREE_TOL[p.name]["obs"]
    else:
        L = p.setup.episode_length
        tr = jax.tree.map(lambda x: x[B0:, :L], p.out["tr"])
        mjx_returns = tr.reward.sum(axis=1)
        early = max(np.abs(tr.next_obs[e, :5] - run.next_obs[:5]).max() for e, run in enumerate(p.free))
        print(f"{p.name} obs over 5 steps {early:.2e}; returns gym {p.gym_returns.mean():.1f} ± "
              f"{p.gym_returns.std():.1f}, mjx {mjx_returns.mean():.1f} ± {mjx_returns.std():.1f}")
        assert early < 1e-3
        np.testing.assert_array_equal(tr.truncated[:, -1], True)  # the time limit ends the episode
        assert not tr.truncated[:, :-1].any() and not tr.terminated.any()
        # Chaos decorrelates the trajectories, so only the statistics are compared: means within 5%.
        assert abs(mjx_returns.mean() - p.gym_returns.mean()) < 0.05 * abs(p.gym_returns.mean())
        assert abs(mjx_returns.std() - p.gym_returns.std()) < 0.5 * p.gym_returns.std() + 5.0


def _resets(p: Parity):
    """(slot, t) of the first step of every auto-reset episode in the free-running slots."""
    done = p.out["tr"].terminated | p.out["tr"].truncated  # [B, T]
    slots, ts = np.nonzero(done[p.setup.tf_slots :, :-1])
    return slots + p.setup.tf_slots, ts + 1


def test_auto_reset_draws_fresh_initial_states(parity: Parity):
    p = parity
    tr = p.out["tr"]
    slots, ts = _resets(p)
    assert len(slots) >= p.setup.free_slots  # every free slot ended at least one episode
    starts_q = np.concatenate([tr.qpos[slots, ts], tr.qpos[p.setup.tf_slots :, 0]])
    starts_v = np.concatenate([tr.qvel[slots, ts], tr.qvel[p.setup.tf_slots :, 0]])
    starts = np.concatenate([starts_q, starts_v], axis=1)
    dist = np.abs(starts[:, None] - starts[None]).max(-1) + np.eye(len(starts))
    assert dist.min() > 1e-4, "two episodes started from the same state"
    s = p.env.task.reset_noise_scale
    init = np.asarray(p.env.init_qpos)
    assert np.all(np.abs(tr.qpos[slots, ts] - init) <= s * (1 + 1e-5))
    if p.env.task.qvel_noise == "uniform":
        assert np.all(np.abs(tr.qvel[slots, ts]) <= s * (1 + 1e-5))
    # The obs after a reset is the reset state's; final_obs kept the terminal observation.
    np.testing.assert_allclose(tr.obs[slots, ts], observation(p.env.task, tr.qpos[slots, ts], tr.qvel[slots, ts]), atol=1e-6)
    # Episode counter: number of finished episodes so far, per slot.
    done = tr.terminated | tr.truncated
    np.testing.assert_array_equal(p.out["episode"], np.cumsum(done, axis=1))
