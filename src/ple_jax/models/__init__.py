"""Networks: temporal U-Net ε_θ, PLE encoder f, inverse dynamics, bundled as a Planner."""

from ple_jax.models.encoder import PLEEncoder
from ple_jax.models.inverse_dynamics import InverseDynamics
from ple_jax.models.planner import Planner, count_params
from ple_jax.models.unet import TemporalUnet

__all__ = ["PLEEncoder", "InverseDynamics", "Planner", "TemporalUnet", "count_params"]
