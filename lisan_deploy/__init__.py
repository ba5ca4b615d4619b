"""lisan-deploy: spiking actor networks from TD3 training to a fixed-point neuromorphic target.

This package holds what the parts share: configuration, environment names, errors and file helpers.
It imports without torch.
"""

__version__ = "0.1.0"
