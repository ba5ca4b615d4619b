"""The TD3 training loop: data collection, updates, evaluation and checkpoints, for one seed or a group.

A run directory holds:
    run.json         the run's configuration (actor, TD3, loop) as plain data
    latest.pt        the actor at the last evaluation (format "lisan-actor", see checkpoint.py)
    best.pt          the actor of the best evaluation so far
    resume.pt        the whole training state (networks, optimisers, replay buffer, random generators,
                     the episode in progress), written right after each evaluation (resume_state.py)
    curve.csv        the learning curve; curve.png its plot, written at the end of a run

`lisan-train --seeds 0-9` trains K seeds of one configuration in one process: their actors and critics
are ensembles updated together (td3.py); each seed keeps everything else of a single run (its
environment, first reset with its seed; replay buffer; numpy generator for random actions,
exploration noise and sampling; target-noise generator; observation statistics; evaluations,
checkpoints and learning curve). A single run is a trainer of one seed: seed k of a group computes
what the single run of seed k computes, operation for operation, except where batching changes
rounding (the critics' one-column last layer and, for Poisson or uniform coding, the order of the
encoders' random draws). A group folder holds group.json and one run directory per seed, s<seed>/,
as a single run writes it. Starting and resuming folders: run_folder.py.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from lisan_deploy.atomic import write_text_atomic
from lisan_deploy.config import ActorConfig, FineTuneConfig, FineTuneMethod, check_config
from lisan_deploy.envs import continuous_action_space, make_env, resolve_env_id
from lisan_deploy.errors import LisanError
from lisan_deploy.seeds import SEED_LIMIT

from .actor import build_actor
from .buffer import ReplayBuffer
from .checkpoint import actor_checkpoint, save_torch_atomic
from .critic import TwinCritic
from .denormals import flushed_denormals, start_workers_flushed
from .evaluate import DEAD_SAMPLE, evaluate, evaluate_policy, output_saturation
from .finetune import IntegerBehaviour, Source, distill_update, integer_engine, teacher_of
from .resume_state import save_resume_point, stack_batches, state_tensors
from .td3 import TD3Agent, TD3Config, set_learning_rate

EVAL_SEED_OFFSET = 10_000  # evaluation episodes use seeds seed + 10000 + i
OBSERVE_EVERY = 500
# out_never / out_always / out_constant: fractions of output neurons silent / firing at every timestep /
# with the same spike count for every state, on the last 1,000 stored observations (the float actor's
# spikes; empty for DAN); out_dead_actions: action dimensions whose whole population is constant, one
# value for every state (evaluate.OutputHealth). A dead action shows even while the rest learns.
CURVE_FIELDS = ("step", "episodes", "eval_return", "eval_return_std", "eval_length", "wall_s", "steps_per_s",
                "out_never", "out_always", "out_constant", "out_dead_actions")


@dataclass
class LoopConfig:
    env: str = "hopper"
    total_steps: int = 1_000_000
    seed: int = 0
    eval_every: int = 10_000
    eval_episodes: int = 10
    eval_max_steps: int = 1000
    threads: int = 0  # torch intra-op threads; 0 keeps torch's default

    def __post_init__(self) -> None:
        check_config("training loop", [
            (self.total_steps >= 1, "total_steps must be at least 1"),
            (0 <= self.seed < SEED_LIMIT, "seed must lie in [0, 2^63)"),
            (self.eval_every >= 1 and self.eval_episodes >= 1 and self.eval_max_steps >= 1,
             "eval_every, eval_episodes and eval_max_steps must be at least 1"),
            (self.threads >= 0, "threads must not be negative (0: torch's default)"),
        ])


@dataclass
class RunConfig:
    actor: ActorConfig
    td3: TD3Config
    loop: LoopConfig
    fine_tune: FineTuneConfig | None = None  # set: fixed-point fine-tuning of a trained actor (finetune.py)
    recipe: str = "paper"  # whose defaults the values above were resolved from (recipe.py); a record only

    def __post_init__(self) -> None:
        td3, actor = self.td3, self.actor
        if td3.poisson_anneal and (actor.architecture != "spiking" or actor.coding != "pop-det"):
            raise LisanError(f"poisson_anneal mixes Poisson coding into a pop-det spiking actor's input; this "
                             f"actor is {actor.architecture} with {actor.coding} coding")
        if td3.drive_penalty and actor.architecture != "spiking":
            raise LisanError(f"drive_penalty acts on a spiking actor's output layer; this actor is "
                             f"{actor.architecture}")
        if self.fine_tune is not None and td3.drive_penalty:
            raise LisanError("fixed-point fine-tuning trains the bit-true actor's own loss: the float drives "
                             "of drive_penalty do not apply to it (docs/fine-tuning.md)")
        if self.fine_tune is not None and (td3.poisson_anneal or td3.actor_lr_warmup or td3.actor_delay):
            raise LisanError("fixed-point fine-tuning continues a trained actor: the early-training schedules "
                             "poisson_anneal, actor_lr_warmup and actor_delay do not apply to it")

    def to_dict(self) -> dict:
        d = {"actor": self.actor.to_dict(), "td3": dataclasses.asdict(self.td3), "loop": dataclasses.asdict(self.loop),
             "recipe": self.recipe}
        if self.fine_tune is not None:
            d["fine_tune"] = self.fine_tune.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RunConfig":
        td3 = dict(d["td3"], critic_hidden=tuple(d["td3"]["critic_hidden"]))
        fine_tune = FineTuneConfig(**d["fine_tune"]) if d.get("fine_tune") else None
        return cls(ActorConfig.from_dict(d["actor"]), TD3Config(**td3), LoopConfig(**d["loop"]), fine_tune,
                   d.get("recipe", "paper"))


def complete_actor_config(cfg: ActorConfig, env) -> ActorConfig:
    """Fill in observation and action sizes and the action limit from the environment."""
    act_dim, limit = continuous_action_space(env)
    return cfg.replace(obs_dim=int(np.prod(env.observation_space.shape)), act_dim=act_dim, act_limit=limit)


TEACHER = "teacher.pt"  # a fine-tuning run's float source actor, written at its start


@dataclass
class Seat:
    """One seed of the trainer: everything a run has besides the networks, which the seeds share as
    one ensemble (td3.py)."""

    seed: int
    run_dir: Path
    env: object
    eval_env: object
    rng: np.random.Generator  # random actions, exploration noise, replay sampling
    buffer: ReplayBuffer
    noise: torch.Generator  # target-policy noise
    obs: np.ndarray | None = None
    episodes: int = 0
    history: list = field(default_factory=list)
    best_return: float = -math.inf
    reset_state: dict | None = None  # the environment generator's state before this episode's reset
    actions: list = field(default_factory=list)  # this episode's actions so far


class Trainer:
    """TD3 for the seeds `seeds` of one configuration, in lockstep: one environment step for every seed,
    then one update of all their networks together. A single run is one seed, in `folder` itself; a
    group (`grouped`) keeps seed k in folder/s<k>/. With run.fine_tune (one seed), fixed-point
    fine-tuning of `source` (None when resumed: the teacher and weights come from the folder)."""

    def __init__(self, folder: str | Path, run: RunConfig, seeds: list[int], grouped: bool = False,
                 source: Source | None = None):
        self.folder, self.run, self.seeds, self.grouped = Path(folder), run, list(seeds), grouped
        self.fine_tune = ft = run.fine_tune
        if ft is not None and (grouped or len(self.seeds) != 1):
            raise LisanError("a seed group trains new runs; fixed-point fine-tuning takes one actor at a time")
        if run.loop.threads:
            torch.set_num_threads(run.loop.threads)
        start_workers_flushed()
        self.env_id = resolve_env_id(run.loop.env)
        self.teacher = self.behaviour = None
        self.warm_critics = False  # td3 fine-tuning from a bare actor: critic-only updates first
        actors, critics, self.seats = [], [], []
        for seed in self.seeds:
            torch.manual_seed(seed)  # each seed's draws in the same order, alone or in a group
            env = make_env(self.env_id, seed=seed)
            actors.append(self._new_actor(env, source))
            critics.append(TwinCritic(run.actor.obs_dim, run.actor.act_dim, run.td3.critic_hidden))
            noise = torch.Generator()
            noise.set_state(torch.get_rng_state())  # where a run's global generator is after its networks
            self.seats.append(Seat(seed, self.folder / f"s{seed}" if grouped else self.folder, env,
                                   make_env(self.env_id), np.random.default_rng(seed),
                                   ReplayBuffer(run.actor.obs_dim, run.actor.act_dim, run.td3.buffer_size), noise))
        self.agent = TD3Agent(actors, run.td3, critics, generators=[s.noise for s in self.seats],
                              fixed_point=None if ft is None else ft.fixed_point)
        if ft is not None:
            self.behaviour = IntegerBehaviour(ft.fixed_point, self.env_id)
            if source is not None and source.state is not None and ft.method is FineTuneMethod.TD3:
                self._continue_from(source.state)
        self.step = 0
        self.wall_offset = 0.0  # wall time of the earlier processes of a resumed run
        self.resume_step = None  # the step of the last resume point written or loaded
        # Called with the trainer every `observe_every` steps and after each evaluation (lisan-sweep's
        # status file); it must not touch the training state.
        self.observer = None
        self.observe_every = OBSERVE_EVERY
        self.folder_lock = None  # the open lock file of the folder while this trainer may write it
        self.trained_steps = 0  # the steps the folder had trained when it was opened (resume: its curve too)

    def _new_actor(self, env, source: Source | None):
        """A seed's actor: a new one, or for fine-tuning the source's (the teacher's) weights."""
        run, ft = self.run, self.fine_tune
        if ft is None:
            run.actor = complete_actor_config(run.actor, env)
            return build_actor(run.actor)
        from .bit_true import fixed_point_config

        if source is None:  # resumed: the teacher was written at the start, the weights come from resume.pt
            from .checkpoint import load_actor

            teacher, _ = load_actor(self.folder / TEACHER)
        else:
            teacher = source.actor
            run.actor = teacher.config
            if not ft.weight_shifts:
                ft.weight_shifts = fixed_point_config(teacher, ft.bits, ft.target).weight_shifts
        self.teacher = teacher_of(teacher)
        self.warm_critics = ft.method is FineTuneMethod.TD3 and (source is None or source.state is None) \
            and ft.critic_warmup > 0
        actor = build_actor(run.actor)
        actor.load_state_dict(teacher.state_dict())
        return actor

    def _continue_from(self, state: dict) -> None:
        """TD3 fine-tuning from a run directory: its critics, targets, optimisers and replay buffer."""
        self.agent.load_member_tensors([state_tensors(state, self.run.actor)], updates=0)
        for opt, lr in ((self.agent.actor_opt, self.run.td3.actor_lr), (self.agent.critic_opt, self.run.td3.critic_lr)):
            set_learning_rate(opt, lr)
        self.seats[0].buffer.load_state_dict(state["buffer"])

    def seed_run(self, seat: Seat) -> RunConfig:
        """The configuration of one seed's run (its run.json)."""
        return dataclasses.replace(self.run, loop=dataclasses.replace(self.run.loop, seed=seat.seed))

    @property
    def history(self) -> list[dict]:
        """A single run's evaluations."""
        return self.seats[0].history

    # -- the loop ---------------------------------------------------------------------------------
    def reset_env(self, k: int) -> None:
        # The first reset of a run was seeded in make_env; later ones draw from the env's own generator.
        seat = self.seats[k]
        seat.reset_state = seat.env.unwrapped.np_random.bit_generator.state
        seat.actions = []
        seat.obs, _ = seat.env.reset()
        if self.behaviour is not None:
            self.behaviour.refresh(self.agent.actor.member(0))  # the netlist of the weights as they are now
        else:  # fine-tuning keeps the source's statistics: they are folded into the observation quantizer
            self.agent.actor.norms[k].update(seat.obs)

    def select_actions(self) -> np.ndarray:
        """Every seed's action: random at first, then the actor's (fine-tuning: the integer actor's) with
        Gaussian exploration noise."""
        limit, act_dim = self.run.actor.act_limit, self.run.actor.act_dim
        if self.behaviour is not None:  # fine-tuning: the integer actor itself acts, never random actions
            actions = self.behaviour(self.seats[0].obs)[None]
        elif self.step < self.run.td3.start_steps:
            return np.stack([s.rng.uniform(-limit, limit, act_dim).astype(np.float32) for s in self.seats])
        else:
            obs = torch.as_tensor(np.stack([s.obs for s in self.seats]), dtype=torch.float32).unsqueeze(1)
            with torch.no_grad():
                actions = self.agent.actor(obs)[:, 0].numpy()
        return np.stack([np.clip(a + s.rng.normal(0.0, self.run.td3.expl_noise * limit, act_dim), -limit, limit)
                         .astype(np.float32) for a, s in zip(actions, self.seats)])

    def train(self, progress: bool = True) -> list[dict]:
        """Train to run.loop.total_steps. Returns a single run's evaluations (a group's first seed's;
        every seed's are its seat's `history`)."""
        from tqdm import tqdm

        loop = self.run.loop
        self.start_time = time.perf_counter()
        many = f" x{len(self.seeds)} seeds" if len(self.seeds) > 1 else ""
        bar = tqdm(total=loop.total_steps, initial=self.step, disable=not progress, unit="step",
                   dynamic_ncols=True, mininterval=1.0, desc=f"{self.run.actor.preset} {self.env_id}{many}")
        if self.seats[0].history:
            bar.set_postfix(self.progress_fields())
        if self.step == 0:
            for k in range(len(self.seats)):
                self.reset_env(k)
            if self.fine_tune is not None and not self.history:
                self.evaluate_and_save()  # step 0: the post-training integer actor, where fine-tuning starts
                self.save_resume_point()
        try:
            while self.step < loop.total_steps:
                self.advance(bar)
        except KeyboardInterrupt:
            bar.close()
            self._report_interruption()
            raise
        bar.close()
        self._write_curve_plots()
        self.close()
        return self.history

    def advance(self, bar) -> None:
        """One environment step of every seed, its updates, and on schedule an evaluation and a resume point."""
        loop = self.run.loop
        ended = []
        for k, (seat, action) in enumerate(zip(self.seats, self.select_actions())):
            next_obs, reward, terminated, truncated, _ = seat.env.step(action)
            seat.buffer.add(seat.obs, action, reward, next_obs, terminated)
            if self.fine_tune is None:
                self.agent.actor.norms[k].update(next_obs)
            seat.obs = next_obs
            seat.actions.append(action)
            if terminated or truncated:
                ended.append(k)
        self.step += 1
        self.learn()
        evaluation = self.step % loop.eval_every == 0 or self.step == loop.total_steps
        if evaluation:
            self.evaluate_and_save()
            bar.set_postfix(self.progress_fields())
        bar.update(1)
        for k in ended:
            self.seats[k].episodes += 1
            self.reset_env(k)
        if evaluation:
            self.save_resume_point()
        if self.observer is not None and (evaluation or self.step % self.observe_every == 0):
            self.observer(self)

    def close(self) -> None:
        """Give up the folder (its lock): another process may resume it from now on."""
        if self.folder_lock is not None:
            self.folder_lock.close()
            self.folder_lock = None

    def curve_title(self, seat: Seat) -> str:
        ft = self.fine_tune
        what = "" if ft is None else f", fine-tuned at {ft.bits} bits ({ft.method.value}; integer actor)"
        recipe = "" if self.run.recipe == "paper" else f", {self.run.recipe}'s recipe"
        seed = f", seed {seat.seed}" if self.grouped else ""
        return f"{self.run.actor.preset} on {self.env_id}{recipe}{what}{seed}"

    def _write_curve_plots(self) -> None:
        for seat in self.seats:
            write_curve_plot(seat.history, seat.run_dir / "curve.png", self.curve_title(seat))

    def _report_interruption(self) -> None:
        """Ctrl-C: draw the curves so far and say what --resume will redo."""
        import sys

        self._write_curve_plots()
        if self.resume_step is None:
            what = "no resume point yet: --resume starts again from step 0"
        else:
            what = (f"the resume point (resume.pt) is at step {self.resume_step}: --resume redoes the "
                    f"{self.step - self.resume_step} steps after it")
        print(f"lisan-train: interrupted at step {self.step}; {what}", file=sys.stderr)

    def progress_fields(self) -> dict:
        """The last evaluation for the progress line: a run's with its output population's silent /
        saturated / constant shares, a group's mean, min and max."""
        if len(self.seats) > 1:
            last = [s.history[-1]["eval_return"] for s in self.seats]
            return {"eval mean": f"{np.mean(last):.1f}", "min": f"{min(last):.1f}", "max": f"{max(last):.1f}"}
        last = self.history[-1]
        fields = {"eval": f"{last['eval_return']:.1f}"}
        if last.get("out_never") is not None:
            fields["out silent/saturated"] = f"{last['out_never']:.0%}/{last['out_always']:.0%}"
        if last.get("out_constant") is not None:
            fields["out constant"] = f"{last['out_constant']:.0%}"
        if last.get("out_dead_actions"):
            fields["dead actions"] = str(last["out_dead_actions"])
        return fields

    def learn(self) -> None:
        """The update of this step, if any: TD3 (after start_steps), or with fine-tuning its method."""
        td3, ft = self.run.td3, self.fine_tune
        if self.seats[0].buffer.size < td3.batch_size:
            return
        if ft is None and not (self.step >= td3.first_update and self.step % td3.update_every == 0):
            return
        sample = lambda: stack_batches([s.buffer.sample(td3.batch_size, s.rng) for s in self.seats])  # noqa: E731
        with flushed_denormals():
            if ft is None:
                for _ in range(td3.update_every):
                    self.agent.update(sample())
            elif ft.method is FineTuneMethod.DISTILL:
                distill_update(self.agent, sample().obs[0], self.teacher)
            else:
                self.agent.update(sample(), critic_only=self.warm_critics and self.step <= ft.critic_warmup)

    def evaluate_and_save(self) -> None:
        """Every seed's evaluation (fine-tuning: the integer actor's own returns, the engine on the netlist
        lisan-export writes) into its folder: curve, latest.pt, best.pt."""
        loop, ft = self.run.loop, self.fine_tune
        wall = self.wall_offset + time.perf_counter() - self.start_time
        for k, seat in enumerate(self.seats):
            actor = self.agent.actor.member(k).eval()
            seed0 = seat.seed + EVAL_SEED_OFFSET
            if ft is None:
                result = evaluate(actor, seat.eval_env, loop.eval_episodes, seed0, loop.eval_max_steps)
            else:
                engine = integer_engine(actor, ft.fixed_point, self.env_id)
                result = evaluate_policy(engine.act, seat.eval_env, loop.eval_episodes, seed0, loop.eval_max_steps)
            saturation = output_saturation(actor, seat.buffer.recent_obs(DEAD_SAMPLE))
            ckpt = actor_checkpoint(actor, self.env_id, self.step, seat.seed, result.mean,
                                    fixed_point=None if ft is None else ft.fixed_point)
            seat.best_return = record_evaluation(seat.run_dir, seat.history, ckpt, result, saturation,
                                                 seat.episodes, wall, seat.best_return)

    def save_resume_point(self) -> None:
        """Every seed's resume.pt; a group's committed together (resume_state.py)."""
        save_resume_point(self)


def record_evaluation(run_dir: Path, history: list[dict], ckpt: dict, result, saturation, episodes: int,
                      wall: float, best_return: float) -> float:
    """An evaluation into a run folder: its row appended to `history` and curve.csv, the checkpoint as
    latest.pt (and best.pt when it beats `best_return`). Returns the best return so far."""
    never, always, constant, dead_actions = (None,) * 4 if saturation is None else (
        round(saturation.never, 4), round(saturation.always, 4), round(saturation.constant, 4),
        saturation.dead_actions)
    step = ckpt["step"]
    history.append({
        "step": step, "episodes": episodes, "eval_return": result.mean,
        "eval_return_std": result.std, "eval_length": float(result.lengths.mean()),
        "wall_s": round(wall, 2), "steps_per_s": round(step / max(wall, 1e-9), 2),
        "out_never": never, "out_always": always, "out_constant": constant, "out_dead_actions": dead_actions,
    })
    write_curve_csv(history, run_dir / "curve.csv")
    save_torch_atomic(ckpt, run_dir / "latest.pt")
    if result.mean > best_return:
        save_torch_atomic(ckpt, run_dir / "best.pt")
        return result.mean
    return best_return


def write_curve_csv(history: list[dict], path: Path) -> None:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CURVE_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    write_text_atomic(path, out.getvalue())


def write_curve_plot(history: list[dict], path: Path, title: str) -> None:
    if not history:
        return
    from lisan_deploy.plotting import pyplot, save_figure

    plt = pyplot()

    steps = np.array([h["step"] for h in history])
    mean = np.array([h["eval_return"] for h in history])
    std = np.array([h["eval_return_std"] for h in history])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, mean, marker="o", ms=3)
    ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (mean ± std)")
    ax.set_title("\n".join(textwrap.wrap(title, 52)))  # a fine-tune's title is longer than the plot is wide
    ax.grid(alpha=0.3)
    save_figure(fig, path, dpi=120)


class RunExists(LisanError):
    """`folder` already holds a run (or a seed group): resume it rather than start another there."""

    def __init__(self, folder: Path):
        super().__init__(f"{folder} already holds a run: resume it instead of starting one there")
        self.folder = folder

    def __reduce__(self):  # pickled by its folder (a trial's error crosses Ray), not by its message
        return type(self), (self.folder,)


class TotalBelowTrained(LisanError):
    """A new step total below the steps a run (or group) has already trained."""

    def __init__(self, total: int, reached: int, folder: Path):
        super().__init__(f"a total of {total} steps is below the {reached} steps {folder} has already trained; "
                         f"give a total of at least {reached}")
        self.total, self.reached, self.folder = total, reached, folder

    def __reduce__(self):
        return type(self), (self.total, self.reached, self.folder)


class SeedOfGroup(LisanError):
    """`folder` is one seed of the seed group in `group`: only the group resumes."""

    def __init__(self, folder: Path, group: Path):
        super().__init__(f"{folder} is one seed of a group trained together: resume the group ({group}) instead")
        self.folder, self.group = folder, group

    def __reduce__(self):
        return type(self), (self.folder, self.group)


