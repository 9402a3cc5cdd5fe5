"""gymnasium's Hopper-v5 on MJX: obs [11] = (qpos[1:6], qvel[6]), action [3]; forward velocity obs[5]."""

from ple_jax.tasks.locomotion import LOCOMOTION_FEATURES, LOCOMOTION_PEOPLE, d4rl_sizes, gait_features, locomotion_env, locomotion_model
from ple_jax.tasks.record import ScoreReference, Task

TASK = Task(
    name="hopper",
    obs_dim=11,
    act_dim=3,
    env_factory=locomotion_env("hopper"),
    mj_model=locomotion_model("hopper"),
    reference=ScoreReference(random=-20.272305, expert=3234.3, source="d4rl"),
    height=0,
    forward_velocity=5,
    gait_features=gait_features(5, 8),
    gait_feature_names=LOCOMOTION_FEATURES,
    people=LOCOMOTION_PEOPLE,
    behavior={},
    d4rl_sizes=d4rl_sizes({"random": 45_240, "medium": 2_187, "medium-replay": 2_041, "medium-expert": 3_214, "expert": 1_028}, 402_000),
)
