"""MJX locomotion env behind Brax's `Env` API, equal to gymnasium's v5 Hopper, Walker2d, HalfCheetah.

    env = LocomotionEnv(HOPPER)
    state = env.reset(key)                  # State: obs [O], reward [], done [], pipeline_state mjx.Data
    state = env.step(state, action)         # action [A]; one env step = frame_skip physics steps
    jax.vmap(env.step)(states, actions)     # [B, ...] batches; every method is pure and jittable

Physics: gymnasium's XML loaded from the installed gymnasium package, put on the device with
`mjx.put_model` unchanged (same solver, iterations, tolerance, contacts) except the line search's
iteration cap, 50 -> `task.ls_iterations` (8; see "Line search" below). MJX runs in float32
(gymnasium in float64). Measured on CPU against gymnasium's own envs, one env step from gymnasium's
(qpos, qvel) with the same action (300-500 random-action steps, tests/envs/test_gym_parity.py) agrees
within (max abs error)

    task          qpos     qvel     obs      reward
    hopper        2.0e-7   6.6e-6   6.6e-6   4.4e-6
    walker2d      6.4e-7   1.3e-4   1.2e-4   4.9e-6
    halfcheetah   6.3e-6   3.2e-4   3.2e-4   1.5e-5

(qvel reaches 42 rad/s, so the qvel errors are ~1e-5 relative). Free-running from the same initial
state under the same actions, Hopper stays within 1.2e-6 and Walker2d within 1.1e-5 in qpos until
they terminate (on the same step, after 24-100 steps); HalfCheetah is chaotic (obs 1e-4 apart after 5 steps, ~1 after 50), and
agrees in return statistics: mean return of a fixed gait over 8 episodes of 200 steps 257.7 vs 257.8.

RK4 tasks (Hopper, Walker2d) do not call `mjx.step`: its `rungekutta4` unrolls its stages, so one env
step compiles four copies of forward dynamics. `_rk4` is the same tableau and the same operations as
`mujoco.mjx._src.forward.rungekutta4` (+ `_advance`) with the four stages in one `lax.scan`, which cuts
the XLA compile time of a batched Hopper step from 34 s to 13 s on a 2-core CPU. It agrees with
`mjx.step` to float32 rounding (one env step: qpos 7e-8, qvel 2.4e-5 at |qvel| up to 42) and is
equally close to gymnasium. It needs hinge/slide joints only and no actuator activations (checked at
construction), which holds for these three models.

Line search: MJX runs the Newton solver's line search as a `lax.scan` of `ls_iterations` steps whose
finished iterations are no-ops (`lax.cond`); under vmap the cond becomes a select, so a batch executes all
50 iterations in every Newton iteration of every forward pass (16 per Hopper/Walker2d env step). Run
unbatched on CPU, a search takes 0-7 iterations, or 24-25 where it bisects to float32 resolution without
improving the cost (so its result is discarded). With the cap at 8 (`benchmarks/mjx_linesearch.py`, 64 envs
x 300 steps under the committed SAC policies, stochastic actions; results/mjx_linesearch_cpu.json):
Hopper and Walker2d are bitwise those of the cap at 50, teacher-forced and free-running; HalfCheetah
differs in 4 of 19 200 teacher-forced steps, by at most 6e-8 in qpos and 3.8e-6 in qvel (float32
rounding; its agreement with gymnasium is 3e-4), which its chaos grows in 4 of 64 free runs. A batch of
256 envs steps 3.5x (Hopper), 4.2x (Walker2d), 3.9x (HalfCheetah) faster on this 2-core CPU, and 1024
Walker2d envs 4.2x faster on an H100 (results/h100-s9/). Pass `ls_iterations=None` (make_env) for 50.

reset/reset_to leave the derived fields of `pipeline_state` (xpos, contacts, ...) as `mjx.make_data`
made them: only qpos and qvel are set, the solver warm start is zero as after gymnasium's
mj_resetData, and the first `step` recomputes everything from (qpos, qvel). Nothing here reads the
derived fields; call `mjx.forward(env.mjx_model, state.pipeline_state)` if you need them at reset.
Skipping that forward pass keeps one more copy of forward dynamics out of every jitted rollout.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from ple_jax.errors import require
from ple_jax.envs.tasks import LocomotionTask, observation, sample_initial_state, step_terms

Array = jax.Array

# RK4 tableau of MuJoCo / MJX: stage i evaluates forward dynamics at (qpos0 + A[i] h k_{i-1}, ...),
# weights B, stage times C (stage 0 is the plain forward pass at the current state).
_RK4_A = np.array([0.0, 0.5, 0.5, 1.0])
_RK4_B = np.array([1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0])
_RK4_C = np.array([0.0, 0.5, 0.5, 1.0])


def _rk4(m: mjx.Model, d0: mjx.Data) -> mjx.Data:
    """One RK4 physics step (mjx.step with integrator RK4) with the stages in a lax.scan."""
    h = m.opt.timestep
    dtype = d0.qvel.dtype

    def stage(carry, tableau):
        qvel_sum, qacc_sum, kqvel, d = carry
        a, b, c = tableau
        kqpos = d0.qpos + h * (a * kqvel)  # _integrate_pos for hinge/slide joints
        kqvel = d0.qvel + (a * d.qacc) * h
        d = mjx.forward(m, d.replace(qpos=kqpos, qvel=kqvel, time=d0.time + c * h))
        return (qvel_sum + b * kqvel, qacc_sum + b * d.qacc, kqvel, d), None

    zeros = jnp.zeros_like(d0.qvel)
    tableau = tuple(jnp.asarray(x, dtype) for x in (_RK4_A, _RK4_B, _RK4_C))
    (qvel_sum, qacc_sum, _, d1), _ = jax.lax.scan(stage, (zeros, zeros, d0.qvel, d0), tableau)
    # _advance: velocities with the weighted acceleration, positions with the weighted velocity.
    return d1.replace(
        qpos=d0.qpos + h * qvel_sum,
        qvel=d0.qvel + qacc_sum * h,
        time=d0.time + h,
        qacc_warmstart=d1.qacc,
    )


class LocomotionEnv(Env):
    """Brax `Env` over MJX for one `LocomotionTask`; see the module docstring for precision.

    state.metrics holds gymnasium's info terms of the last step: x_position, x_velocity,
    reward_forward, reward_ctrl, and for Hopper/Walker2d reward_survive and z_distance_from_origin.
    state.info is left to wrappers (see `FreshAutoResetWrapper`).
    """

    def __init__(self, task: LocomotionTask):
        self.task = task
        self.mj_model = mujoco.MjModel.from_xml_path(task.xml_path)
        m = self.mj_model
        self._rk4 = m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
        if self._rk4:
            free_or_ball = (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL)
            if any(t in free_or_ball for t in m.jnt_type) or m.na:
                raise ValueError(f"{task.name}: the scanned RK4 step supports hinge/slide joints without activations")
        elif m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
            raise ValueError(f"{task.name}: unsupported integrator {m.opt.integrator}")
        if task.ls_iterations is not None:
            require(task.ls_iterations >= 1, f"{task.name}: ls_iterations must be >= 1 or None, got {task.ls_iterations}")
            m.opt.ls_iterations = min(int(task.ls_iterations), int(m.opt.ls_iterations))
        self.mjx_model = mjx.put_model(m)
        self.init_qpos = jnp.asarray(m.qpos0, jnp.float32)  # [nq] gymnasium's init_qpos
        self.init_qvel = jnp.zeros((m.nv,), jnp.float32)  # [nv] gymnasium's init_qvel
        self._dt = float(m.opt.timestep) * task.frame_skip

    # -- sizes ---------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Seconds per env step: timestep * frame_skip (0.008 Hopper/Walker2d, 0.05 HalfCheetah)."""
        return self._dt

    @property
    def obs_size(self) -> int:
        """O = nq - 1 + nv."""
        return self.mj_model.nq - 1 + self.mj_model.nv

    @property
    def observation_size(self) -> int:
        return self.obs_size

    @property
    def action_size(self) -> int:
        return self.mj_model.nu

    @property
    def episode_length(self) -> int:
        """gymnasium's max_episode_steps (TimeLimit), 1000 by default."""
        return self.task.episode_length

    @property
    def backend(self) -> str:
        return "mjx"

    # -- dynamics ------------------------------------------------------------------------------
    def reset(self, rng: Array) -> State:
        """A fresh initial state drawn with gymnasium's reset noise from `rng`."""
        qpos, qvel = sample_initial_state(self.task, self.init_qpos, self.init_qvel, rng)
        return self.reset_to(qpos, qvel)

    def reset_to(self, qpos: Array, qvel: Array) -> State:
        """State at given [nq] positions and [nv] velocities (e.g. gymnasium's or D4RL's)."""
        data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=jnp.asarray(qpos, data.qpos.dtype), qvel=jnp.asarray(qvel, data.qvel.dtype))
        zero = jnp.zeros((), data.qpos.dtype)
        # gymnasium's reset info (x_position, z_distance_from_origin); the step terms start at zero.
        metrics = {"x_position": data.qpos[0], "x_velocity": zero, "reward_forward": zero, "reward_ctrl": zero}
        if self.task.has_health:
            metrics["reward_survive"] = zero
            metrics["z_distance_from_origin"] = data.qpos[1] - self.init_qpos[1]
        return State(
            pipeline_state=data,
            obs=observation(self.task, data.qpos, data.qvel),
            reward=zero,
            done=zero,
            metrics=metrics,
        )

    def physics_step(self, data: mjx.Data, action: Array) -> mjx.Data:
        """frame_skip physics steps with ctrl = action (MJX clamps it to ctrlrange)."""
        data = data.replace(ctrl=jnp.asarray(action, data.ctrl.dtype))
        m = self.mjx_model
        frame = (lambda d: _rk4(m, d)) if self._rk4 else (lambda d: mjx.step(m, d))
        data, _ = jax.lax.scan(lambda d, _: (frame(d), None), data, None, length=self.task.frame_skip)
        return data

    def step(self, state: State, action: Array) -> State:
        """One env step: gymnasium's `step` minus the TimeLimit (see FreshAutoResetWrapper)."""
        before = state.pipeline_state
        data = self.physics_step(before, action)
        reward, terminated, metrics = step_terms(self.task, before.qpos, data.qpos, data.qvel, action, self.dt)
        if self.task.has_health:
            metrics["z_distance_from_origin"] = data.qpos[1] - self.init_qpos[1]
        return state.replace(
            pipeline_state=data,
            obs=observation(self.task, data.qpos, data.qvel),
            reward=reward.astype(data.qpos.dtype),
            done=terminated.astype(data.qpos.dtype),
            metrics={**state.metrics, **metrics},  # keep keys that outer wrappers (brax EvalWrapper) added
        )
