"""Configuration as plain data (no torch): the actor and the named presets of the LISAN paper, the
fixed-point configuration, TD3's hyperparameters and fixed-point fine-tuning's, and the runtime's backends.

An `ActorConfig` fully describes an actor network: the training code builds a torch module from it,
the exporter reads it to quantize, and it travels in every checkpoint as a plain dict. `TD3Config` is
the update of training/td3.py's hyperparameters, `FineTuneConfig` that of training/finetune.py.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .choice import Choice
from .errors import LisanError
from .fixedpoint.arith import weight_bits_problem
from .fixedpoint.encoder import Coding, count_channels
from .fixedpoint.lif import LateralTopology
from .fixedpoint.profile import Target
from .fixedpoint.reset import Reset


class Architecture(Choice):
    """What kind of network the actor is."""

    SPIKING = "spiking"  # population-coded spiking network (LISAN, PopSAN)
    DAN = "dan"          # deep MLP actor, TD3's own (no spikes: float ONNX only)


class Surrogate(Choice):
    """The derivative dO/dV that training uses in place of the spike's (a step, whose derivative is zero
    almost everywhere). The forward spike O = [V > Vth] is the same under every shape, and so is the
    actor that is exported and deployed: the surrogate shapes only how the weights were learned. With
    x = V - Vth and w the surrogate window (`surrogate_window`):

    - `rectangle`:    dO/dV = [|x| < w]                     (LISAN eq. 9, PopSAN's code). Zero outside
                      the window: a neuron whose voltage stays outside it for every input learns nothing.
    - `fast-sigmoid`: dO/dV = 1 / (1 + |x| / w)^2           (SuperSpike: Zenke & Ganguli, Neural Comput.
                      30(6), 2018). The rectangle's peak (1) and area (2 w), with tails that fall as
                      1/x^2 and never reach zero.
    """

    RECTANGLE = "rectangle"
    FAST_SIGMOID = "fast-sigmoid"

    @property
    def code(self) -> int:
        """The shape's number in the native kernel (training/csrc/spiking_recurrence.cpp)."""
        return list(Surrogate).index(self)


class NeuronModel(Choice):
    """Where a spiking neuron's bias and lateral input enter it (training/neurons.py states the equations).
    Both run the same reset, decays, threshold and spikes; with current decay a, r(t) the reset's
    decayed voltage (fixedpoint/reset.py):

    - `paper`: I(t) = a I(t-1) + W x(t) + b,  V(t) = r(t) + I(t) + W_N O(t-1)   (LISAN eqs. 3, 7, 8).
      The bias accumulates in the current (a steady drive of b / (1 - a)); the lateral term enters
      one step's voltage.
    - `xylo`:  I1(t) = a I1(t-1) + W x(t),  I2(t) = a I2(t-1) + W_N O(t-1),
               V(t) = r(t) + I1(t) + I2(t) + b                                   (Xylo's IAF neuron).
      The bias is added to the voltage every step; the lateral term is synapse 2, a current that decays
      as synapse 1 does. An actor of this model maps onto Xylo with rounding as the only change
      (docs/xylo.md); the paper's model does not.
    """

    PAPER = "paper"
    XYLO = "xylo"

    @property
    def bias_in_voltage(self) -> bool:
        """The bias is added to every step's voltage, not to the current."""
        return self is NeuronModel.XYLO

    @property
    def lateral_in_current(self) -> bool:
        """W_N O(t-1) is added to a decaying current, not to one step's voltage."""
        return self is NeuronModel.XYLO


class Backend(Choice):
    """What runs a netlist in closed loop (runtime/backends.py)."""

    NUMPY = "numpy"  # the runtime engine, runtime/engine.py
    ONNX = "onnx"    # the integer ONNX model written by lisan-export beside the netlist, in onnxruntime
    C = "c"          # C99 generated from the netlist, compiled by the system compiler, called by ctypes
    XYLOSIM = "xylosim"  # SynSense's bit-accurate Xylo simulator, for netlists of profile xylo-v2


# The names of each choice, for flag help texts (lisan-train).
CODINGS, LATERALS, RESETS, SURROGATES = Coding.values(), LateralTopology.values(), Reset.values(), Surrogate.values()
NEURON_MODELS = NeuronModel.values()
# The actor fields that hold a choice, by the enum that names its values.
ACTOR_CHOICES = {"architecture": Architecture, "coding": Coding, "reset": Reset, "lateral": LateralTopology,
                 "surrogate": Surrogate, "neuron_model": NeuronModel}


def check_config(what: str, checks: list[tuple[bool, str]]) -> None:
    """Raise a one-line LisanError for the first (ok, message) check that fails."""
    for ok, message in checks:
        if not ok:
            raise LisanError(f"invalid {what}: {message}")


@dataclass(frozen=True)
class ActorConfig:
    """Everything that defines an actor. Field names double as `lisan-train` flags (`--voltage-decay`).

    `obs_dim`, `act_dim` and `act_limit` are filled in from the environment.
    """

    preset: str = "lisan"
    architecture: Architecture = Architecture.SPIKING
    hidden: tuple[int, ...] = (256, 256)
    # population coding
    encoder_pop: int = 10
    decoder_pop: int = 10
    coding: Coding = Coding.POP_DET
    mean_range: tuple[float, float] = (-3.0, 3.0)
    std_init: float = math.sqrt(0.15)
    encoder_threshold: float = 0.999
    # The `count` coding (no receptive fields): how many of the last observation dimensions take two input
    # channels, their positive and negative parts, instead of one offset count (fixedpoint/encoder.py).
    count_split: int = 0
    # spiking neurons
    timesteps: int = 5
    threshold: float = 0.5
    current_decay: float = 0.5
    voltage_decay: float = 0.5
    reset: Reset = Reset.SOFT
    lateral: LateralTopology = LateralTopology.FULL
    lateral_k: int = 8  # neighbours per neuron for the `band` topology
    lateral_init_std: float = 0.05
    # Whether the output population has lateral weights too (the hidden layers have them wherever
    # `lateral` connects). False for a chip whose readout neurons have no recurrent synapses (Xylo).
    output_lateral: bool = True
    # Spikes a hidden neuron may fire in one timestep: O(t) = min(floor(V(t) / Vth), m), each
    # subtracted (soft reset), as Xylo's hidden neurons do (m = 31). 1: the paper's single spike
    # O(t) = [V(t) > Vth]. The output population fires at most one spike a step (Xylo's readout).
    hidden_max_spikes: int = 1
    # Where the bias and the lateral term enter a neuron (NeuronModel's docstring): the paper's, or
    # Xylo's (bias on the voltage, lateral weights as a second decaying synaptic current).
    neuron_model: NeuronModel = NeuronModel.PAPER
    # The training gradient's shape (Surrogate's docstring): the paper's eq. 9 rectangle. The fast
    # sigmoid's tails pass a gradient to every neuron, and under it the output voltages spread far from
    # threshold and whole action populations die (docs/dead-outputs.md).
    surrogate: Surrogate = Surrogate.RECTANGLE
    surrogate_window: float = 0.5
    # observation normalisation (running z-score, clipped)
    obs_norm: bool = True
    obs_clip: float = 3.0
    # filled in from the environment
    obs_dim: int = 0
    act_dim: int = 0
    act_limit: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "mean_range", tuple(float(m) for m in self.mean_range))
        for name, kind in ACTOR_CHOICES.items():
            object.__setattr__(self, name, kind.coerce(getattr(self, name)))
        checks = [
            *((isinstance(getattr(self, name), kind), kind.refusal(getattr(self, name), name))
              for name, kind in ACTOR_CHOICES.items()),
            (len(self.hidden) >= 1 and min(self.hidden) > 0, "hidden needs at least one positive layer size"),
            (self.timesteps >= 1, "timesteps must be at least 1"),
            (self.encoder_pop >= 1 and self.decoder_pop >= 1, "populations must have at least one neuron"),
            (0.0 <= self.current_decay <= 1.0 and 0.0 <= self.voltage_decay <= 1.0, "decays must lie in [0, 1]"),
            (self.threshold > 0 and self.encoder_threshold > 0, "thresholds must be positive"),
            (self.std_init > 0, "std_init must be positive"),
            (self.lateral_k >= 2 and self.lateral_k % 2 == 0, "lateral_k must be an even number >= 2"),
            (self.count_split >= 0 and (self.obs_dim == 0 or self.count_split <= self.obs_dim),
             "count_split must lie in 0..obs_dim"),
            (self.count_split == 0 or self.coding is Coding.COUNT, "count_split is a setting of the count coding"),
            (self.hidden_max_spikes >= 1, "hidden_max_spikes must be at least 1"),
            (self.hidden_max_spikes == 1 or self.reset is Reset.SOFT,
             "hidden_max_spikes above 1 subtracts every spike's threshold: it needs the soft reset"),
            (self.act_limit > 0, "act_limit must be positive"),
            (self.surrogate_window > 0, "surrogate_window must be positive"),
            (self.obs_clip > 0, "obs_clip must be positive"),
            (self.lateral_init_std >= 0, "lateral_init_std must not be negative"),
            (all(math.isfinite(x) for x in (self.threshold, self.encoder_threshold, self.current_decay,
                                           self.voltage_decay, self.std_init, self.lateral_init_std,
                                           self.obs_clip, self.act_limit, *self.mean_range)),
             "its numbers must be finite"),
        ]
        check_config("actor configuration", checks)
        if self.lateral is LateralTopology.BAND:
            out = self.out_pop_dim if self.act_dim and self.output_lateral else 0
            too_small = [n for n in (*self.hidden, out) if 0 < n <= self.lateral_k]
            if too_small:
                raise LisanError(f"invalid actor configuration: lateral_k={self.lateral_k} needs layers larger than k")

    @property
    def in_pop_dim(self) -> int:
        """The input channels of the first spiking layer: receptive fields, or the count coding's channels."""
        if self.coding is Coding.COUNT:
            return count_channels(self.obs_dim, self.count_split)
        return self.obs_dim * self.encoder_pop

    @property
    def out_pop_dim(self) -> int:
        return self.act_dim * self.decoder_pop

    @property
    def spiking_sizes(self) -> tuple[int, ...]:
        """Sizes of the spiking layers: the hidden layers, then the output population."""
        return (*self.hidden, self.out_pop_dim)

    @property
    def layer_laterals(self) -> tuple[LateralTopology, ...]:
        """The lateral topology of each spiking layer: `lateral` for the hidden layers, and for the output
        population too unless `output_lateral` is false."""
        out = self.lateral if self.output_lateral else LateralTopology.NONE
        return (*(self.lateral for _ in self.hidden), out)

    def to_dict(self) -> dict:
        """Plain data. A field added after checkpoints existed is left out at its default, so that the
        configuration of every actor that does not use it is written as before, byte for byte."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        d["mean_range"] = list(self.mean_range)
        for name in ACTOR_CHOICES:  # plain strings: a checkpoint never refers to these classes
            d[name] = getattr(self, name).value
        for name, default in LATER_FIELDS.items():
            if d[name] == default:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ActorConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise LisanError(f"unknown actor configuration fields: {', '.join(sorted(unknown))}")
        # A configuration written before the surrogate had a choice trained with the rectangle.
        return cls(**{"surrogate": Surrogate.RECTANGLE.value, **d})

    def require_papers_neuron(self, target: str) -> None:
        """Refuse, in one line, an actor of Xylo's neuron model for a `target` that runs the paper's neuron."""
        if self.neuron_model is not NeuronModel.PAPER:
            raise LisanError(f"neuron model {self.neuron_model.value}: {target} runs the paper's neuron (the bias in "
                             "the current, the lateral term on the voltage); an actor of Xylo's neuron model deploys "
                             "on Xylo (the xylo target)")

    def replace(self, **changes) -> "ActorConfig":
        return dataclasses.replace(self, **changes)


# Fields added after configurations were first written, with their defaults (`ActorConfig.to_dict`).
LATER_FIELDS = {"output_lateral": True, "count_split": 0, "hidden_max_spikes": 1, "neuron_model": "paper"}


# Paper defaults (LISAN, Table 1): Vth 0.5, a 0.5, b 0.5, T 5, populations 10, hidden 256-256.
_SPIKING = dict(architecture=Architecture.SPIKING, coding=Coding.POP_DET, threshold=0.5, current_decay=0.5,
                voltage_decay=0.5)
_HARD, _SOFT, _NONE, _FULL = Reset.HARD, Reset.SOFT, LateralTopology.NONE, LateralTopology.FULL
PRESETS: dict[str, dict] = {
    "dan": dict(architecture=Architecture.DAN, lateral=_NONE, reset=_HARD),
    "popsan": dict(_SPIKING, reset=_HARD, lateral=_NONE),
    "popsan-sr": dict(_SPIKING, reset=_SOFT, lateral=_NONE),
    "popsan-li": dict(_SPIKING, reset=_HARD, lateral=_FULL),
    "lisan": dict(_SPIKING, reset=_SOFT, lateral=_FULL),
    # The constants of PopSAN's public code (combra-lab/pop-spiking-deep-rl): voltage decay 0.75.
    "popsan-ref": dict(_SPIKING, reset=_HARD, lateral=_NONE, voltage_decay=0.75),
    # LISAN sized for SynSense's Xylo Audio 2 (16 input channels, 1000 hidden, 8 readout neurons; docs/xylo.md):
    # Hopper's 11 observations as event counts on 16 channels (the last 5 split by sign), 2 x 256 LISN with
    # lateral weights, 2 readout neurons per action without (the readout has no recurrent synapses), T = 8.
    "lisan-xylo": dict(_SPIKING, reset=_SOFT, lateral=_FULL, output_lateral=False, coding=Coding.COUNT,
                       count_split=5, encoder_pop=1, decoder_pop=2, timesteps=8, hidden=(256, 256),
                       hidden_max_spikes=31, neuron_model=NeuronModel.XYLO),
}


# What a spiking actor trains with, unless told otherwise, beyond TD3's own defaults (TD3Config, the
# paper's). PopSAN's actor learning rate, and its warm-up over the first 10,000 updates: the first
# critic's action gradient is the same for every state, and at full speed Adam drives every output
# neuron silent or saturated within a few hundred actor steps, with an action dead at 40k in 6 of 10
# LISAN and 8 of 10 PopSAN seeds on Hopper; with the warm-up 0 of 10 LISAN seeds, but 3 of 10 PopSAN
# seeds. The drive penalty keeps every output neuron's drive where its first voltage lies in the
# surrogate's window, and with it no seed of either is dead at 40k (docs/dead-outputs.md).
# `actor_lr_warmup=0, drive_penalty=0` is the paper's training.
SPIKING_TD3_DEFAULTS = {"actor_lr": 1e-4, "actor_lr_warmup": 10_000, "drive_penalty": 1.0}
DEFAULT_STEPS = 1_000_000  # environment steps of a new training run


def td3_defaults(actor: ActorConfig) -> dict:
    """The TD3Config fields an actor of this architecture trains with by default beyond TD3Config's."""
    return dict(SPIKING_TD3_DEFAULTS) if actor.architecture is Architecture.SPIKING else {}


def preset_config(name: str, **overrides) -> ActorConfig:
    """The configuration of preset `name`, with any field overridden."""
    if name not in PRESETS:
        raise LisanError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    fields = dict(PRESETS[name], preset=name)
    fields.update({k: v for k, v in overrides.items() if v is not None})
    return ActorConfig(**fields)

# Observation normalisation: x_norm = clip((x - mean) / sqrt(var + OBS_NORM_EPS), -obs_clip, obs_clip).
OBS_NORM_EPS = 1.1920928955078125e-07  # float32 machine epsilon, as PopSAN's normaliser


@dataclass(frozen=True)
class FixedPointConfig:
    """What turns a float spiking actor into one integer actor: the weight width and, per spiking
    layer, the weight exponent K (docs/fixed-point.md). Post-training export picks K by the bound
    analysis; a checkpoint fine-tuned under the bit-true forward records the K it was trained with,
    and the exporter then uses exactly these, so that the netlist is the actor that was trained."""

    bits: int
    weight_shifts: tuple[int, ...]
    target: Target = Target.LISAN  # xylo: weight_shifts are Xylo's three stage shifts (input, recurrent, readout)

    def __post_init__(self) -> None:
        object.__setattr__(self, "weight_shifts", tuple(int(k) for k in self.weight_shifts))
        object.__setattr__(self, "target", Target.coerce(self.target))
        bits_problem = weight_bits_problem(self.bits)
        xylo = self.target is Target.XYLO
        check_config("fixed-point configuration", [
            (isinstance(self.target, Target), Target.refusal(self.target, "target")),
            (bits_problem is None, f"bits {bits_problem}"),
            (len(self.weight_shifts) >= 1 and all(0 <= k <= 12 for k in self.weight_shifts),
             "weight_shifts needs one K in 0..12 (the netlist schema's range) per spiking layer"),
            (not xylo or (len(self.weight_shifts) == 3 and max(self.weight_shifts) <= 8),
             "the xylo target's weight_shifts are its three stage shifts (input, recurrent, readout), each 0..8"),
        ])

    def to_dict(self) -> dict:
        """The lisan target writes no target field (its checkpoints are as they always were)."""
        d = {"bits": self.bits, "weight_shifts": list(self.weight_shifts)}
        return d if self.target is Target.LISAN else dict(d, target=self.target.value)

    @classmethod
    def from_dict(cls, d: dict) -> "FixedPointConfig":
        if not isinstance(d, dict) or not {"bits", "weight_shifts"} <= set(d) <= {"bits", "weight_shifts", "target"}:
            raise LisanError("invalid fixed-point configuration: expected the fields bits and weight_shifts "
                             "(and target)")
        return cls(int(d["bits"]), tuple(d["weight_shifts"]), d.get("target", Target.LISAN.value))


@dataclass
class TD3Config:
    """Defaults are the LISAN paper's (and Fujimoto's) values."""

    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    batch_size: int = 100
    gamma: float = 0.99
    tau: float = 0.005
    policy_delay: int = 2
    buffer_size: int = 1_000_000
    expl_noise: float = 0.1
    target_noise: float = 0.2
    noise_clip: float = 0.5
    start_steps: int = 10_000
    # Updates begin at step `update_after` (None: at start_steps) and come `update_every` at a time
    # every `update_every` steps: one update per step on average either way (PopSAN's code: 1000, 50).
    update_after: int | None = None
    update_every: int = 1
    critic_hidden: tuple[int, ...] = (256, 256)
    # The actor's learning rate rises linearly from 0 to actor_lr over the first `actor_lr_warmup` updates
    # (0: actor_lr from the first update), while the critics learn what the random-action data says.
    actor_lr_warmup: int = 0
    # The first `actor_delay` updates train the critics alone; the actor (and its target) stay as
    # initialised and the warm-up counts from the actor's first update. The first critic's action
    # gradient points the same way for every state, and followed it drives every neuron of an output
    # population silent or saturated (docs/dead-outputs.md); 0: the actor learns from the first update.
    actor_delay: int = 0
    # Weight of the output drive penalty in the actor's loss (training/td3.py, drive_penalty): the mean
    # over output neurons, states and timesteps of max(|W x(t) + b - Vth| - w, 0)^2, which is 0 wherever
    # a neuron's first-step voltage V(1) = W x(1) + b lies inside the surrogate's window (so rates 0 and
    # 1 stay reachable) and pulls back a neuron that has left it for every state, as a dead one has, with
    # a gradient that needs no surrogate. 0: the paper's loss.
    drive_penalty: float = 0.0
    # A pop-det actor trains on Poisson-coded input at first: the share of Poisson-coded samples (in the
    # updates and in the actions it collects) falls linearly from 1 to 0 over the first `poisson_anneal`
    # updates, then the deterministic encoder alone, as deployed (0: deterministic from the start).
    poisson_anneal: int = 0

    def __post_init__(self) -> None:
        check_config("TD3 configuration", [
            (all(math.isfinite(x) and x > 0 for x in (self.actor_lr, self.critic_lr)),
             "learning rates must be positive"),
            (self.batch_size >= 1 and self.buffer_size >= self.batch_size,
             "batch_size must be at least 1 and buffer_size at least batch_size"),
            (0 <= self.gamma <= 1, "gamma must lie in [0, 1]"),
            (0 < self.tau <= 1, "tau must lie in (0, 1]"),
            (self.policy_delay >= 1, "policy_delay must be at least 1"),
            (all(math.isfinite(x) and x >= 0 for x in (self.expl_noise, self.target_noise, self.noise_clip)),
             "noise scales and the noise clip must not be negative"),
            (self.start_steps >= 0, "start_steps must not be negative"),
            (self.update_after is None or self.update_after >= 0, "update_after must not be negative"),
            (self.update_every >= 1, "update_every must be at least 1"),
            (self.actor_lr_warmup >= 0, "actor_lr_warmup must not be negative"),
            (self.actor_delay >= 0, "actor_delay must not be negative"),
            (math.isfinite(self.drive_penalty) and self.drive_penalty >= 0, "drive_penalty must not be negative"),
            (self.poisson_anneal >= 0, "poisson_anneal must not be negative"),
            (len(self.critic_hidden) >= 1 and min(self.critic_hidden) >= 1, "critic_hidden needs positive sizes"),
        ])

    def actor_lr_at(self, updates: int) -> float:
        """The actor's learning rate at TD3 update number `updates` (1 for the first), past the delay."""
        updates -= self.actor_delay
        if self.actor_lr_warmup <= 0 or updates >= self.actor_lr_warmup:
            return self.actor_lr
        return self.actor_lr * updates / self.actor_lr_warmup

    def actor_learns_at(self, updates: int) -> bool:
        """Whether TD3 update number `updates` (1 for the first) moves the actor, policy delay aside."""
        return updates > self.actor_delay

    def poisson_share_at(self, updates: int) -> float:
        """The share of Poisson-coded samples once `updates` updates are done (0 for the first after them)."""
        if self.poisson_anneal <= 0 or updates >= self.poisson_anneal:
            return 0.0
        return (self.poisson_anneal - updates) / self.poisson_anneal

    @property
    def first_update(self) -> int:
        """The step from which updates happen."""
        return self.start_steps if self.update_after is None else self.update_after


class FineTuneMethod(Choice):
    """How fixed-point fine-tuning trains the integer actor (training/finetune.py's docstring)."""

    DISTILL = "distill"
    TD3 = "td3"


@dataclass
class FineTuneConfig:
    bits: int
    method: FineTuneMethod = FineTuneMethod.DISTILL
    source: str = ""               # the actor checkpoint or run directory fine-tuning started from
    critic_warmup: int = 10_000    # td3 from a bare actor: steps of critic-only updates first
    weight_shifts: tuple[int, ...] = ()  # the exponents K, fixed at the start (post-training export's choice)
    target: Target = Target.LISAN  # the integer actor trained: lisan-int32's, or Xylo's (xylo-v2)

    def __post_init__(self) -> None:
        self.method = FineTuneMethod.coerce(self.method)
        self.target = Target.coerce(self.target)
        self.weight_shifts = tuple(int(k) for k in self.weight_shifts)
        bits_problem = weight_bits_problem(self.bits)
        check_config("fine-tuning configuration", [
            (isinstance(self.method, FineTuneMethod), FineTuneMethod.refusal(self.method, "method")),
            (isinstance(self.target, Target), Target.refusal(self.target, "target")),
            (bits_problem is None, f"bits {bits_problem}"),
            (self.critic_warmup >= 0, "critic_warmup must not be negative"),
        ])

    @property
    def fixed_point(self) -> FixedPointConfig:
        return FixedPointConfig(self.bits, self.weight_shifts, self.target)

    def to_dict(self) -> dict:
        d = {"bits": self.bits, "method": self.method.value, "source": self.source,
             "critic_warmup": self.critic_warmup, "weight_shifts": list(self.weight_shifts)}
        return d if self.target is Target.LISAN else dict(d, target=self.target.value)
