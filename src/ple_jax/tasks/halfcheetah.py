"""gymnasium's HalfCheetah-v5 on MJX: obs [17] = (qpos[1:9], qvel[9]), action [6]; forward velocity obs[8]."""

from ple_jax.tasks.locomotion import LOCOMOTION_FEATURES, LOCOMOTION_PEOPLE, d4rl_sizes, gait_features, locomotion_env, locomotion_model
from ple_jax.tasks.record import ScoreReference, Task

TASK = Task(
    name="halfcheetah",
    aliases=("half_cheetah", "half-cheetah", "cheetah"),
    obs_dim=17,
    act_dim=6,
    env_factory=locomotion_env("halfcheetah"),
    mj_model=locomotion_model("halfcheetah"),
    reference=ScoreReference(random=-280.178953, expert=12135.0, source="d4rl"),
    height=0,
    forward_velocity=8,
    front_geoms=("f",),  # the front leg (fthigh, fshin, ffoot) is drawn as the near side
    gait_features=gait_features(8, 11),
    gait_feature_names=LOCOMOTION_FEATURES,
    people=LOCOMOTION_PEOPLE,
    behavior={},
    d4rl_sizes=d4rl_sizes({"random": 1_000, "medium": 1_000, "medium-replay": 202, "medium-expert": 2_000, "expert": 1_000}, 202_000),
)
