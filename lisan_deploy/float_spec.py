"""The float actor as plain numpy arrays: what quantization and the float ONNX graph start from.

A spiking actor is a `FloatActorSpec` (the netlist, the integer and float ONNX models and NIR start from
it); a DAN actor (an MLP, no spikes) a `FloatMLPSpec` (its float ONNX model only). training/actor_spec.py
reads a torch actor into them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lisan_deploy.config import ActorConfig


@dataclass(frozen=True)
class FloatLayer:
    weight: np.ndarray               # (N, M)
    bias: np.ndarray                 # (N,)
    lateral: np.ndarray | None       # (N, N) effective (masked) lateral weights, or None


@dataclass(frozen=True)
class FloatActorSpec:
    config: ActorConfig
    obs_mean: np.ndarray             # (obs_dim,) float64
    obs_var: np.ndarray | None       # (obs_dim,) float64, None without observation normalisation
    enc_mean: np.ndarray             # (obs_dim, pop)
    enc_std: np.ndarray              # (obs_dim, pop)
    layers: tuple[FloatLayer, ...]
    dec_weight: np.ndarray           # (act_dim, pop)
    dec_bias: np.ndarray             # (act_dim,)


@dataclass(frozen=True)
class FloatMLPSpec:
    """A DAN actor: action = act_limit * tanh(W_L relu(... relu(W_1 z + b_1) ...) + b_L), z normalised."""
    config: ActorConfig
    obs_mean: np.ndarray             # (obs_dim,) float64
    obs_var: np.ndarray | None       # (obs_dim,) float64, None without observation normalisation
    weights: tuple[np.ndarray, ...]  # (N_out, N_in) per layer, the last one to the action
    biases: tuple[np.ndarray, ...]
