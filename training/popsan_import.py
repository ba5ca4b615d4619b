"""PopSAN's public checkpoints (combra-lab/pop-spiking-deep-rl) as lisan-deploy actors (preset popsan-ref).

PopSAN stores a plain state dict and, separately, the observation statistics (mean, var). Its keys map
one to one onto SpikingActor's: the network semantics are those of the `popsan-ref` preset (hard reset,
current decay 0.5, voltage decay 0.75, threshold 0.5, T 5, deterministic encoder).
"""

from __future__ import annotations

import numpy as np
import torch

from lisan_deploy.config import preset_config
from lisan_deploy.errors import LisanError, shorten

from .actor import SpikingActor


def popsan_key_map(n_hidden: int) -> dict[str, str]:
    keys = {"encoder.mean": "encoder.mean", "encoder.std": "encoder.std",
            "snn.out_pop_layer.weight": f"layers.{n_hidden}.ff.weight",
            "snn.out_pop_layer.bias": f"layers.{n_hidden}.ff.bias",
            "decoder.decoder.weight": "decoder.weight", "decoder.decoder.bias": "decoder.bias"}
    for i in range(n_hidden):
        keys[f"snn.hidden_layers.{i}.weight"] = f"layers.{i}.ff.weight"
        keys[f"snn.hidden_layers.{i}.bias"] = f"layers.{i}.ff.bias"
    return keys


def actor_from_popsan(state_dict: dict, obs_mean, obs_var, act_limit: float = 1.0) -> SpikingActor:
    """Build a `popsan-ref` SpikingActor from PopSAN's state dict and observation statistics."""
    hidden = []
    while f"snn.hidden_layers.{len(hidden)}.weight" in state_dict:
        hidden.append(int(state_dict[f"snn.hidden_layers.{len(hidden)}.weight"].shape[0]))
    needed = set(popsan_key_map(len(hidden)))
    missing = needed - set(state_dict)
    if not hidden or missing:
        raise LisanError(f"not a PopSAN actor state dict (missing {', '.join(sorted(missing)) or 'hidden layers'})")
    _, obs_dim, enc_pop = state_dict["encoder.mean"].shape
    act_dim, _, dec_pop = state_dict["decoder.decoder.weight"].shape
    mean, var = np.asarray(obs_mean, np.float64), np.asarray(obs_var, np.float64)
    if mean.shape != (obs_dim,) or var.shape != (obs_dim,) or np.any(var < 0):
        raise LisanError(f"observation statistics must be two vectors of length {obs_dim} (var >= 0)")
    cfg = preset_config("popsan-ref", obs_dim=int(obs_dim), act_dim=int(act_dim), encoder_pop=int(enc_pop),
                        decoder_pop=int(dec_pop), hidden=tuple(hidden), act_limit=float(act_limit))
    actor = SpikingActor(cfg)
    ours = {dst: state_dict[src].detach().clone().float() for src, dst in popsan_key_map(len(hidden)).items()}
    ours["decoder.weight"] = ours["decoder.weight"].reshape(act_dim, dec_pop)
    ours["obs_norm.mean"] = torch.as_tensor(mean)
    ours["obs_norm.var"] = torch.as_tensor(var)
    ours["obs_norm.count"] = torch.tensor(1.0, dtype=torch.float64)
    try:
        actor.load_state_dict(ours)
    except RuntimeError as exc:
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        detail = lines[1] if len(lines) > 1 else (lines[0] if lines else type(exc).__name__)
        raise LisanError(f"PopSAN weights do not fit this actor: {shorten(detail, 160)}") from None
    return actor.eval()
