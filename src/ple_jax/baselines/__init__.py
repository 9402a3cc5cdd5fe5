"""The paper's baselines on the same backbone, labels and evaluation, behind one Method protocol
(base.py): ple (ours), diffuser, guided, dpo, lora, pt_iql.

    from ple_jax.baselines import adapt, get_method, make_data
    state = adapt("dpo", pre, labels, key, data=make_data(pre, episodes))     # leaves [U, ...]
    m = get_method("dpo"); run_evaluation(env, m.agent(pre, state), m.eval_state(state), cfg)

Modules: base (protocol, cost report, host loop), registry (the methods by name, the one-call adapt),
methods (the six methods), reward_model (Bradley–Terry + classifier guidance), dpo (Diffusion-DPO trainer,
full finetuning), lora (LoRA as a parameter transform), cost (per-user cost measurement),
preference_transformer and iql (PT + IQL).
"""

from ple_jax.baselines.base import BaselineData, Method, make_data
from ple_jax.baselines.registry import METHOD_NAMES, METHODS, adapt, get_method

__all__ = ["METHOD_NAMES", "METHODS", "BaselineData", "Method", "adapt", "get_method", "make_data"]
