"""Training of LISAN actors and the paper's baselines with TD3 (PyTorch)."""
