"""A NIR file written by `lisan-export --nir` as the whole policy again: observation -> action.

    policy = NirPolicy("actor.nir", simulator="norse")      # or "snntorch" (hard reset only)
    action, spikes = policy(obs)                             # (B, act_dim), output spikes (T, B, N)

The graph (Affine -> CubaLIF per spiking layer, nir_export.py) runs in the chosen simulator, stepped T
times per action from zero state; the encoder and decoder are rebuilt from the graph's metadata with
the float actor's own float32 operations (running normalisation, Gaussian fields, integrate-and-fire,
spike-count decoder, tanh), so the policy is the float actor's, computed elsewhere.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from lisan_deploy.config import OBS_NORM_EPS
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.reset import Reset

SIMULATORS = ("norse", "snntorch")


class NirPolicy:
    def __init__(self, source, simulator: str = "norse", allow_inexact: bool = False):
        """`allow_inexact` runs a client on a graph it cannot run exactly (snnTorch on a soft-reset actor:
        its import resets by value); `self.exact` then says False. Without it such a pairing is refused."""
        import nir

        graph = nir.read(str(source)) if not isinstance(source, nir.NIRGraph) else source
        meta = graph.metadata
        from .nir_export import LAYOUTS, LATERAL_LAYOUT

        if meta.get("layout") not in LAYOUTS:
            raise LisanError(f"{source}: not a lisan-export NIR graph (layout {meta.get('layout')!r})")
        self.meta, self.T, self.soft = meta, int(meta["timesteps"]), meta["reset"] == Reset.SOFT
        self.exact = True
        t = lambda k: torch.as_tensor(np.asarray(meta[k]))  # noqa: E731
        self.obs_mean, self.obs_var = t("obs_mean").double(), t("obs_var").double()
        self.enc_mean, self.enc_std = t("encoder_mean").float(), t("encoder_std").float()
        self.dec_w, self.dec_b = t("decoder_weight").float(), t("decoder_bias").float()
        if simulator == "norse":
            import norse.torch as nt
            from norse.torch.functional.reset import reset_subtract, reset_value

            self.net = nt.from_nir(graph, dt=float(meta["dt"]),
                                   reset_method=reset_subtract if self.soft else reset_value)
        elif simulator == "snntorch":
            if meta["layout"] == LATERAL_LAYOUT:
                raise LisanError("the lateral layout relies on a one-step delay of its back edges, verified in "
                                 "Norse only: run it with simulator='norse'")
            if self.soft:
                if not allow_inexact:
                    raise LisanError("snnTorch's NIR import has no subtractive reset: run a soft-reset actor in Norse "
                                     "(or allow_inexact=True to measure how far it drifts)")
                self.exact = False
            from snntorch.import_nir import import_from_nir

            self.net = import_from_nir(copy.deepcopy(graph))  # it rewrites the graph it is given
        else:
            raise LisanError(f"unknown simulator {simulator!r}: one of {', '.join(SIMULATORS)}")
        self.simulator = simulator

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> encoder spikes (T, B, obs_dim * pop), as the float actor computes them."""
        x = obs.float()
        if self.meta["obs_norm"]:
            std = torch.sqrt(self.obs_var + OBS_NORM_EPS).to(torch.float32)
            x = torch.clamp((x - self.obs_mean.to(torch.float32)) / std, -self.meta["obs_clip"], self.meta["obs_clip"])
        a = torch.exp(-0.5 * (x.unsqueeze(-1) - self.enc_mean).pow(2) / self.enc_std.pow(2)).reshape(x.shape[0], -1)
        theta = float(self.meta["encoder_threshold"])
        u, out = torch.zeros_like(a), []
        for _ in range(self.T):
            u = u + a                      # the float encoder's own order: (u - theta e) + A
            e = (u > theta).float()
            out.append(e)
            u = u - theta * e
        return torch.stack(out)

    @torch.no_grad()
    def run_graph(self, encoded: torch.Tensor) -> torch.Tensor:
        """Encoder spikes (T, B, M) -> output-population spikes (T, B, N), the graph stepped from zero state."""
        state, out = None, []
        if self.simulator == "snntorch":
            from snntorch import utils

            utils.reset(self.net)
        for t in range(encoded.shape[0]):
            if self.simulator == "norse":
                o, state = self.net(encoded[t], state)
            else:
                o = self.net(encoded[t])
                o = o[0] if isinstance(o, tuple) else o
            out.append(o)
        return torch.stack(out).float()

    @torch.no_grad()
    def __call__(self, obs) -> tuple[np.ndarray, np.ndarray]:
        obs = torch.as_tensor(np.asarray(obs, np.float32))
        if obs.ndim == 1:
            obs = obs[None]
        spikes = self.run_graph(self.encode(obs))
        act_dim, pop = self.dec_w.shape
        rates = (spikes.sum(0) / spikes.shape[0]).view(obs.shape[0], act_dim, pop)
        action = torch.tanh((rates * self.dec_w).sum(-1) + self.dec_b) * float(self.meta["act_limit"])
        return action.numpy(), spikes.numpy()
