"""Whose training recipe a run follows: the LISAN paper's TD3 schedule, or PopSAN's public code.

A recipe supplies defaults only: any flag given on the command line overrides it. The run's
run.json records the resolved values (and the recipe's name), so a resumed run never consults this.

- `paper` (the default): the LISAN paper's TD3 (Fujimoto's schedule): uniformly random actions for
  10,000 steps, then one update per environment step; the preset's own input coding.
- `popsan`: PopSAN's td3_cuda_norm.py (combra-lab/pop-spiking-deep-rl, commit 5e5b904): random
  actions for 10,000 steps, updates from step 1,000, 50 updates every 50 steps, actor lr 1e-4,
  critic lr 1e-3, and the Poisson population encoder on Hopper and Walker2d (`USE_POISSON`), the
  deterministic one elsewhere. What it does not copy: its observation statistics are updated every 50
  stored observations, ours every step; the same running z-score otherwise.
"""

from __future__ import annotations

from lisan_deploy.choice import Choice
from lisan_deploy.config import Architecture
from lisan_deploy.fixedpoint.encoder import Coding

POPSAN_POISSON_ENVS = ("Hopper", "Walker2d")  # USE_POISSON in PopSAN's script (its -v3; our -v5)


class Recipe(Choice):
    PAPER = "paper"
    POPSAN = "popsan"

    def td3_defaults(self) -> dict:
        """TD3 fields this recipe sets (TD3Config names)."""
        if self is Recipe.POPSAN:
            return {"start_steps": 10_000, "update_after": 1_000, "update_every": 50,
                    "actor_lr": 1e-4, "critic_lr": 1e-3}
        return {}

    def coding(self, env_id: str, architecture: Architecture) -> Coding | None:
        """The input coding this recipe uses on `env_id` (None: the preset's own)."""
        if self is not Recipe.POPSAN or architecture is not Architecture.SPIKING:
            return None
        return Coding.POP_POISSON if env_id.split("-")[0] in POPSAN_POISSON_ENVS else Coding.POP_DET


RECIPES = Recipe.values()
