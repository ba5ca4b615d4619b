"""Training of LISAN actors and the paper's baselines with TD3 (PyTorch), and their fixed-point
fine-tuning through the bit-true integer forward. The Python API (docs/python-api.md):"""

from .actor import build_actor
from .bit_true import BitTrueActor, bit_true_forward, fixed_point_config
from .checkpoint import actor_checkpoint, checkpoint_fixed_point, load_actor

__all__ = ["build_actor", "BitTrueActor", "bit_true_forward", "fixed_point_config", "actor_checkpoint",
           "checkpoint_fixed_point", "load_actor"]
