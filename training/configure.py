"""A new training run as a user asks for it, resolved into the `RunConfig` that trains it.

A `TrainRequest` names the environment, preset, recipe and seed, and holds only the values the user
chose; `run_config(request)` fills in the rest, each from the first of: the value given, the recipe's
default (recipe.py: PopSAN's schedule and coding), the actor family's default (a spiking actor's
learning rate and warm-up: lisan_deploy.config.SPIKING_TD3_DEFAULTS), the preset, the dataclass.
`lisan-train` and every trial of a sweep build their runs this way.

`request_from_settings` reads the same request from plain data keyed by lisan-train's option names
(the [flags] and [axes] of a sweep grid, `actor-lr = 1e-4`), converting each value to its field's type.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping

from lisan_deploy.config import DEFAULT_STEPS, ActorConfig, TD3Config, preset_config, td3_defaults
from lisan_deploy.envs import resolve_env_id
from lisan_deploy.errors import LisanError

from .recipe import Recipe
from .train import LoopConfig, RunConfig

LOOP_FIELDS = ("eval_every", "eval_episodes", "eval_max_steps", "threads")
# Actor fields a request may set over its preset (the rest follow from the environment or the preset).
ACTOR_FIELDS = ("hidden", "coding", "encoder_pop", "decoder_pop", "timesteps", "threshold", "current_decay",
                "voltage_decay", "reset", "lateral", "lateral_k", "lateral_init_std", "surrogate", "surrogate_window",
                "neuron_model", "encoder_threshold", "std_init", "obs_clip")
TD3_FIELDS = tuple(f.name for f in dataclasses.fields(TD3Config) if f.name != "critic_hidden")


@dataclass(frozen=True)
class TrainRequest:
    env: str = "hopper"
    """Environment: a short name (hopper) or a Gymnasium id."""
    preset: str = "lisan"
    """Actor preset (lisan_deploy.config.PRESETS)."""
    recipe: str = Recipe.PAPER.value
    """Whose training recipe supplies the defaults (training/recipe.py)."""
    seed: int = 0
    """Random seed of the run."""
    total_steps: int | None = None
    """Environment steps (default DEFAULT_STEPS)."""
    obs_norm: bool = True
    """Running observation normalisation."""
    actor: Mapping = field(default_factory=dict)
    """ActorConfig fields over the preset (ACTOR_FIELDS)."""
    td3: Mapping = field(default_factory=dict)
    """TD3Config fields chosen by the user: over the recipe's and the actor family's defaults."""
    loop: Mapping = field(default_factory=dict)
    """LoopConfig fields (LOOP_FIELDS)."""

    def __post_init__(self) -> None:
        for what, given, allowed in (("actor", self.actor, ACTOR_FIELDS), ("TD3", self.td3, TD3_FIELDS),
                                     ("training loop", self.loop, LOOP_FIELDS)):
            unknown = sorted(set(given) - set(allowed))
            if unknown:
                raise LisanError(f"{what} setting {unknown[0]!r} is not one of {', '.join(allowed)}")


def run_config(request: TrainRequest) -> RunConfig:
    """The RunConfig of a new training run: `request`'s values, the rest from its recipe and preset."""
    try:
        recipe = Recipe(request.recipe)
    except ValueError:
        raise LisanError(f"unknown recipe {request.recipe!r}: one of {', '.join(r.value for r in Recipe)}") from None
    overrides = dict(request.actor)
    if not request.obs_norm:
        overrides["obs_norm"] = False
    actor = preset_config(request.preset, **overrides)
    coding = recipe.coding(resolve_env_id(request.env), actor.architecture)
    if coding is not None and "coding" not in request.actor and not actor.coding.counts:  # fields' codings only
        actor = actor.replace(coding=coding)
    td3 = {}
    for defaults in (td3_defaults(actor), recipe.td3_defaults(), request.td3):  # the recipe's after: it names its lr
        td3.update(defaults)
    loop = LoopConfig(env=request.env,
                      total_steps=DEFAULT_STEPS if request.total_steps is None else request.total_steps,
                      seed=request.seed,
                      **request.loop)
    return RunConfig(actor, TD3Config(**td3), loop, recipe=recipe.value)


# -- plain data (a sweep grid) to a request -----------------------------------------------------------
_DEFAULTS = {**{f.name: f.default for f in dataclasses.fields(ActorConfig)},
             **{f.name: f.default for f in dataclasses.fields(TD3Config)}}


def _converted(name: str, value):
    """`value` (from TOML/JSON, or a string) as the type of the field `name`; a list for `hidden`."""
    if name == "hidden":
        values = value if isinstance(value, (list, tuple)) else str(value).split()
        return tuple(_number(name, v, int) for v in values)
    default = _DEFAULTS.get(name)
    if isinstance(default, int) and not isinstance(default, bool):
        return _number(name, value, int)
    if isinstance(default, float):
        return _number(name, value, float)
    return str(value)


def _number(name: str, value, kind):
    if isinstance(value, bool):
        raise LisanError(f"{name} = {value!r}: expected {'an integer' if kind is int else 'a number'}")
    try:
        number = kind(value)
    except (TypeError, ValueError):
        raise LisanError(f"{name} = {value!r}: expected {'an integer' if kind is int else 'a number'}") from None
    if kind is int and isinstance(value, float) and value != number:
        raise LisanError(f"{name} = {value!r}: expected an integer")
    return number


def request_from_settings(env: str, preset: str, seed: int, settings: Mapping[str, object]) -> TrainRequest:
    """A TrainRequest from lisan-train option names and values (`actor-lr = 1e-4`, `no-obs-norm = true`,
    `hidden = [64, 64]`, `steps = 300000`), as a sweep grid writes them."""
    kwargs: dict = {"actor": {}, "td3": {}, "loop": {}}
    for key, value in settings.items():
        name = key.lstrip("-").replace("-", "_")
        if name == "no_obs_norm":
            kwargs["obs_norm"] = not value
        elif name == "steps":
            kwargs["total_steps"] = _number(name, value, int)
        elif name == "recipe":
            kwargs["recipe"] = str(value)
        elif name in ACTOR_FIELDS:
            kwargs["actor"][name] = _converted(name, value)
        elif name in TD3_FIELDS:
            kwargs["td3"][name] = _converted(name, value)
        elif name in LOOP_FIELDS:
            kwargs["loop"][name] = _number(name, value, int)
        else:
            raise LisanError(f"unknown setting {key!r} (not an option of a lisan-train run)")
    return TrainRequest(env=env, preset=preset, seed=seed, **kwargs)
