"""Training of LISAN actors and the paper's baselines with TD3 (PyTorch), and their fixed-point
fine-tuning through the bit-true integer forward. The Python API (docs/python-api.md):"""

from lisan_deploy.lazy import lazy_api

_API = {"build_actor": ".actor", "BitTrueActor": ".bit_true", "bit_true_forward": ".bit_true",
        "fixed_point_config": ".bit_true", "actor_checkpoint": ".checkpoint",
        "checkpoint_fixed_point": ".checkpoint", "load_actor": ".checkpoint"}
__all__ = list(_API)
__getattr__, __dir__ = lazy_api(__name__, _API)  # torch loads on first use, not with lisan-train's parser
