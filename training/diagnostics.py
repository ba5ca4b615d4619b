"""What the output population and the gradients that reach it look like during training.

A spiking actor's output population can die: every output neuron silent, or firing at every timestep,
for every state. Its voltages then sit outside the surrogate's window, no gradient passes, and the actor
gives one action whatever the state. `actor_diagnostics` measures the quantities that show it coming,
on a set of observations (the most recent ones in the replay buffer), without changing anything of the
training state (no `.grad` is written, no random generator advances, no parameter moves):

- per spiking layer l: `l{l}_in_window`, the share of its voltages V(t) inside the surrogate's window
  |V - Vth| < window (the surrogate mass: under the rectangle, the share of neuron-timesteps that pass
  a gradient), and
  `l{l}_rate`, its mean firing rate;
- the output layer: `out_never` / `out_always` (shares of neurons silent / firing at every timestep over
  all the observations), `out_dead_neurons` (their sum), `out_constant` (the share of neurons whose spike
  count is the same for every observation: 1.0 is a dead population, whose actor gives one action for
  every state; a neuron that fires at 4 of 5 timesteps whatever the state is as dead as a silent one),
  `out_dead_actions` (action dimensions whose every neuron is constant: that joint never moves),
  the mean and std of
  its voltages and of its feedforward drive W x(t) + b, and the decoder's mean |w| and |b|;
- the action: `act_std` (the std over observations, mean over action dimensions: 0 for an actor that
  ignores the state) and `act_at_limit` (the share of action components beyond 0.99 of the limit);
- the actor's gradient of the TD3 loss -Q1(s, pi(s)) on these observations: `grad_actor` (the norm over
  all actor parameters), `grad_out` (the output layer's weights), `grad_in` (the first layer's);
- the critic's action gradient dQ1/da at a = pi(s): `dqda_norm` (mean over observations of its norm),
  `dqda_agreement` (mean over action dimensions of |mean_s dQ/da_j| / mean_s |dQ/da_j|: 1 when every
  state pushes that action the same way, 0 when the pushes cancel) and `dqda_outward` (the share of
  (state, dimension) pairs where it pushes the action further towards the sign it already has).
"""

from __future__ import annotations

import numpy as np
import torch

from .evaluate import population_shares

DIAGNOSTIC_FIELDS = ("out_never", "out_always", "out_dead_neurons", "out_constant", "out_dead_actions",
                     "out_v_mean", "out_v_std",
                     "out_ff_mean",
                     "out_ff_std", "dec_w_abs", "dec_b_abs", "act_std", "act_at_limit", "grad_actor", "grad_out",
                     "grad_in", "dqda_norm", "dqda_agreement", "dqda_outward")


def _norm(grads) -> float:
    return float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads if g is not None)))


def actor_diagnostics(actor: torch.nn.Module, critic: torch.nn.Module, obs: np.ndarray) -> dict[str, float]:
    """The quantities of the module docstring for a spiking `actor` and its TD3 `critic` (a TwinCritic)
    on raw observations `obs` (n, obs_dim)."""
    cfg = actor.config
    raw = torch.as_tensor(obs, dtype=torch.float32)
    with torch.random.fork_rng():  # a Poisson encoder draws; the training's generators stay untouched
        out = _spike_statistics(actor, raw)
        out.update(_gradient_statistics(actor, critic, raw, cfg.act_limit))
    return out


@torch.no_grad()
def _spike_statistics(actor, raw: torch.Tensor) -> dict[str, float]:
    cfg = actor.config
    training = actor.training
    actor.eval()  # the deterministic encoder, as deployed, whatever a training schedule mixes in
    try:
        trace = actor.trace(raw)
    finally:
        actor.train(training)
    out: dict[str, float] = {}
    for depth, (spikes, volts) in enumerate(zip(trace["spikes"], trace["volts"]), start=1):
        out[f"l{depth}_in_window"] = float((volts - cfg.threshold).abs().lt(cfg.surrogate_window).double().mean())
        out[f"l{depth}_rate"] = float(spikes.mean())
    spikes, volts = trace["spikes"][-1], trace["volts"][-1]
    health = population_shares(spikes, cfg.act_dim)
    below = trace["spikes"][-2] if len(trace["spikes"]) > 1 else trace["encoder"]
    drive = actor.layers[-1].feedforward(below)
    actions = trace["action"]
    out.update(
        out_never=health.never, out_always=health.always, out_constant=health.constant,
        out_dead_actions=health.dead_actions, out_v_mean=float(volts.mean()), out_v_std=float(volts.std()),
        out_ff_mean=float(drive.mean()), out_ff_std=float(drive.std()),
        dec_w_abs=float(actor.decoder.weight.abs().mean()), dec_b_abs=float(actor.decoder.bias.abs().mean()),
        act_std=float(actions.std(dim=0).mean()) if len(actions) > 1 else 0.0,
        act_at_limit=float((actions.abs() > 0.99 * cfg.act_limit).double().mean()),
    )
    out["out_dead_neurons"] = out["out_never"] + out["out_always"]
    return out


def _gradient_statistics(actor, critic, raw: torch.Tensor, limit: float) -> dict[str, float]:
    obs = actor.obs_norm(raw)
    params = [p for p in actor.parameters() if p.requires_grad]
    action = actor.policy(obs)
    loss = -critic(obs, action, only_first=True).mean()
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    by_param = {id(p): g for p, g in zip(params, grads)}
    act = action.detach().requires_grad_(True)
    (dqda,) = torch.autograd.grad(critic(obs, act, only_first=True).sum(), act)
    agreement = dqda.mean(0).abs() / dqda.abs().mean(0).clamp_min(1e-30)
    return {
        "grad_actor": _norm(grads),
        "grad_out": _norm([by_param.get(id(actor.layers[-1].ff.weight))]),
        "grad_in": _norm([by_param.get(id(actor.layers[0].ff.weight))]),
        "dqda_norm": float(dqda.norm(dim=1).mean()),
        "dqda_agreement": float(agreement.mean()),
        "dqda_outward": float(((dqda * act.detach()) > 0).double().mean()),
    }
