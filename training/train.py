"""The TD3 training loop: data collection, updates, evaluation, checkpoints and resume.

A run directory holds:
    run.json         the run's configuration (actor, TD3, loop) as plain data
    latest.pt        the actor at the last evaluation (format "lisan-actor", see checkpoint.py)
    best.pt          the actor of the best evaluation so far
    resume.pt        the whole training state (networks, optimisers, replay buffer, random generators,
                     environment generator), written at the first episode end after each evaluation
    curve.csv        the learning curve; curve.png its plot, written at the end of a run

Resume: `resume.pt` is saved only at an episode boundary, where the training environment's state is
entirely its random generator. Restoring it with the network, optimiser, buffer and generator states
makes a resumed run continue exactly as the uninterrupted run would have.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lisan_deploy.atomic import lock_folder, write_text_atomic
from lisan_deploy.seeds import SEED_LIMIT
from lisan_deploy.config import ActorConfig, FineTuneConfig, FineTuneMethod, check_config
from lisan_deploy.envs import continuous_action_space, make_env, resolve_env_id
from lisan_deploy.errors import LisanError, shorten

from .actor import build_actor
from .buffer import ReplayBuffer
from .checkpoint import actor_checkpoint, load_torch_file, save_torch_atomic
from .denormals import flushed_denormals, start_workers_flushed
from .evaluate import DEAD_SAMPLE, evaluate, evaluate_policy, output_saturation
from .finetune import IntegerBehaviour, Source, distill_update, integer_engine, teacher_of
from .td3 import TD3Agent, TD3Config

EVAL_SEED_OFFSET = 10_000  # evaluation episodes use seeds seed + 10000 + i
OBSERVE_EVERY = 500
# out_never / out_always / out_constant: fractions of output neurons silent / firing at every timestep /
# with the same spike count for every state, on the last 1,000 stored observations (the float actor's
# spikes; empty for DAN): a dead output population (out_constant 1: one action for every state) shows.
CURVE_FIELDS = ("step", "episodes", "eval_return", "eval_return_std", "eval_length", "wall_s", "steps_per_s",
                "out_never", "out_always", "out_constant")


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
        if self.fine_tune is not None and (td3.poisson_anneal or td3.actor_lr_warmup):
            raise LisanError("fixed-point fine-tuning continues a trained actor: the early-training schedules "
                             "poisson_anneal and actor_lr_warmup do not apply to it")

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


class Trainer:
    def __init__(self, run_dir: str | Path, run: RunConfig, source: Source | None = None):
        """`source`: the trained actor a new fine-tuning run starts from (None: a new training run, or
        a resumed one, whose state is loaded afterwards)."""
        self.run_dir = Path(run_dir)
        self.run = run
        loop = run.loop
        if loop.threads:
            torch.set_num_threads(loop.threads)
        start_workers_flushed()
        self.env_id = resolve_env_id(loop.env)
        torch.manual_seed(loop.seed)
        self.env = make_env(self.env_id, seed=loop.seed)
        self.eval_env = make_env(self.env_id)
        self.fine_tune = ft = run.fine_tune
        self.teacher = self.behaviour = None
        self.warm_critics = False  # td3 fine-tuning from a bare actor: critic-only updates first
        if ft is None:
            run.actor = complete_actor_config(run.actor, self.env)
            actor = build_actor(run.actor)
        else:
            from .bit_true import fixed_point_config

            if source is None:  # resumed: the teacher was written at the start, the weights come from resume.pt
                from .checkpoint import load_actor

                teacher, _ = load_actor(self.run_dir / TEACHER)
            else:
                teacher = source.actor
                run.actor = teacher.config
                if not ft.weight_shifts:
                    ft.weight_shifts = fixed_point_config(teacher, ft.bits).weight_shifts
            self.teacher = teacher_of(teacher)
            actor = build_actor(run.actor)
            actor.load_state_dict(teacher.state_dict())
            self.warm_critics = ft.method is FineTuneMethod.TD3 and (source is None or source.state is None) \
                and ft.critic_warmup > 0
        self.agent = TD3Agent(actor, run.td3, fixed_point=None if ft is None else ft.fixed_point)
        if ft is not None:
            self.behaviour = IntegerBehaviour(self.agent.actor, ft.fixed_point, self.env_id)
        self.buffer = ReplayBuffer(run.actor.obs_dim, run.actor.act_dim, run.td3.buffer_size)
        if source is not None and source.state is not None and ft.method is FineTuneMethod.TD3:
            self._continue_from(source.state)
        self.rng = np.random.default_rng(loop.seed)
        self.step = 0
        self.episodes = 0
        self.history: list[dict] = []
        self.best_return = -math.inf
        self.wall_offset = 0.0  # wall time of the earlier processes of a resumed run
        self.resume_step = None  # the step of the last resume point written or loaded
        self.obs = None
        # Called with the trainer every `observe_every` steps and after each evaluation (lisan-sweep's
        # status file); it must not touch the training state.
        self.observer = None
        self.observe_every = OBSERVE_EVERY
        self.folder_lock = None  # the open lock file of run_dir while this trainer may write it
        self.trained_steps = 0  # the steps the folder had trained when it was opened (resume: its curve too)

    # -- state that survives an interruption ------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "format": "lisan-train-state", "version": 1,
            "run": self.run.to_dict(),
            "agent": self.agent.state_dict(),
            "actor_opt": self.agent.actor_opt.state_dict(),
            "critic_opt": self.agent.critic_opt.state_dict(),
            "updates": self.agent.updates,
            "buffer": self.buffer.state_dict(),
            "step": self.step, "episodes": self.episodes,
            "history": json.dumps(self.history), "best_return": self.best_return,
            "wall_s": self.wall_offset + (time.perf_counter() - self.start_time),
            "rng": json.dumps(self.rng.bit_generator.state),
            "env_rng": json.dumps(self.env.unwrapped.np_random.bit_generator.state),
            "torch_rng": torch.get_rng_state(),
        }

    def _continue_from(self, state: dict) -> None:
        """TD3 fine-tuning from a run directory: its critics, targets, optimisers and replay buffer."""
        self.agent.load_state_dict(state["agent"])
        self.agent.actor_opt.load_state_dict(state["actor_opt"])
        self.agent.critic_opt.load_state_dict(state["critic_opt"])
        for opt, lr in ((self.agent.actor_opt, self.run.td3.actor_lr), (self.agent.critic_opt, self.run.td3.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = lr
        self.buffer.load_state_dict(state["buffer"])

    def load_state_dict(self, s: dict) -> None:
        self.agent.load_state_dict(s["agent"])
        self.agent.actor_opt.load_state_dict(s["actor_opt"])
        self.agent.critic_opt.load_state_dict(s["critic_opt"])
        self.agent.updates = s["updates"]
        self.buffer.load_state_dict(s["buffer"])
        self.step, self.episodes = s["step"], s["episodes"]
        self.resume_step = self.step
        self.history = json.loads(s["history"])
        self.best_return = s["best_return"]
        self.wall_offset = s["wall_s"]
        self.rng.bit_generator.state = json.loads(s["rng"])
        self.env.unwrapped.np_random.bit_generator.state = json.loads(s["env_rng"])
        torch.set_rng_state(s["torch_rng"])

    # -- the loop ---------------------------------------------------------------------------------
    def select_action(self) -> np.ndarray:
        limit, act_dim = self.run.actor.act_limit, self.run.actor.act_dim
        if self.behaviour is not None:  # fine-tuning: the integer actor itself acts, never random actions
            action = self.behaviour(self.obs)
        elif self.step < self.run.td3.start_steps:
            return self.rng.uniform(-limit, limit, act_dim).astype(np.float32)
        else:
            with torch.no_grad():
                action = self.agent.actor(torch.as_tensor(self.obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
        noise = self.rng.normal(0.0, self.run.td3.expl_noise * limit, act_dim)
        return np.clip(action + noise, -limit, limit).astype(np.float32)

    def reset_env(self) -> None:
        # The first reset of a run was seeded in make_env; later ones draw from the env's own generator.
        self.obs, _ = self.env.reset()
        if self.behaviour is not None:
            self.behaviour.refresh()  # the netlist of the weights as they are now
        else:  # fine-tuning keeps the source's statistics: they are folded into the observation quantizer
            self.agent.actor.obs_norm.update(self.obs)

    def train(self, progress: bool = True) -> list[dict]:
        from tqdm import tqdm

        loop = self.run.loop
        self.start_time = time.perf_counter()
        save_resume_at_episode_end = False
        bar = tqdm(total=loop.total_steps, initial=self.step, disable=not progress, unit="step",
                   dynamic_ncols=True, mininterval=1.0, desc=f"{self.run.actor.preset} {self.env_id}")
        if self.history:
            bar.set_postfix(self.progress_fields())
        self.reset_env()
        if self.fine_tune is not None and self.step == 0 and not self.history:
            self.evaluate_and_save()  # step 0: the post-training integer actor, where fine-tuning starts
            save_resume_at_episode_end = True
        try:
            self._loop(bar, save_resume_at_episode_end)
        except KeyboardInterrupt:
            bar.close()
            self._report_interruption()
            raise
        bar.close()
        write_curve_plot(self.history, self.run_dir / "curve.png", self.curve_title())
        self.close()
        return self.history

    def close(self) -> None:
        """Give up the run folder (its lock): another process may resume it from now on."""
        if self.folder_lock is not None:
            self.folder_lock.close()
            self.folder_lock = None

    def curve_title(self) -> str:
        ft = self.fine_tune
        what = "" if ft is None else f", fine-tuned at {ft.bits} bits ({ft.method.value}; integer actor)"
        recipe = "" if self.run.recipe == "paper" else f", {self.run.recipe}'s recipe"
        return f"{self.run.actor.preset} on {self.env_id}{recipe}{what}"

    def _report_interruption(self) -> None:
        """Ctrl-C: draw the curve so far and say what --resume will redo (resume.pt waits for an episode end)."""
        import sys

        write_curve_plot(self.history, self.run_dir / "curve.png", self.curve_title())
        if self.resume_step is None:
            what = "no resume point yet: --resume starts this run again from step 0"
        else:
            what = (f"the resume point (resume.pt) is at step {self.resume_step}: --resume redoes the "
                    f"{self.step - self.resume_step} steps after it")
        print(f"lisan-train: interrupted at step {self.step}; {what}", file=sys.stderr)

    def _loop(self, bar, save_resume_at_episode_end: bool) -> None:
        loop = self.run.loop
        while self.step < loop.total_steps:
            action = self.select_action()
            next_obs, reward, terminated, truncated, _ = self.env.step(action)
            self.buffer.add(self.obs, action, reward, next_obs, terminated)
            if self.fine_tune is None:
                self.agent.actor.obs_norm.update(next_obs)
            self.obs = next_obs
            self.step += 1
            self.learn()
            if self.step % loop.eval_every == 0 or self.step == loop.total_steps:
                self.evaluate_and_save()
                bar.set_postfix(self.progress_fields())
                save_resume_at_episode_end = True
            bar.update(1)
            if self.observer is not None and (self.step % self.observe_every == 0 or self.step % loop.eval_every == 0):
                self.observer(self)
            if terminated or truncated:
                self.episodes += 1
                if save_resume_at_episode_end:
                    save_torch_atomic(self.state_dict(), self.run_dir / "resume.pt")
                    self.resume_step = self.step
                    save_resume_at_episode_end = False
                self.reset_env()

    def progress_fields(self) -> dict:
        """The last evaluation for the progress line, with the output population's silent / saturated share."""
        last = self.history[-1]
        fields = {"eval": f"{last['eval_return']:.1f}"}
        if last.get("out_never") is not None:
            fields["out silent/saturated"] = f"{last['out_never']:.0%}/{last['out_always']:.0%}"
        if last.get("out_constant") is not None:
            fields["out constant"] = f"{last['out_constant']:.0%}"
        return fields

    def learn(self) -> None:
        """The update of this step, if any: TD3 (after start_steps), or with fine-tuning its method."""
        td3, ft = self.run.td3, self.fine_tune
        if self.buffer.size < td3.batch_size:
            return
        if ft is None and not (self.step >= td3.first_update and self.step % td3.update_every == 0):
            return
        with flushed_denormals():
            if ft is None:
                for _ in range(td3.update_every):
                    self.agent.update(self.buffer.sample(td3.batch_size, self.rng))
            elif ft.method is FineTuneMethod.DISTILL:
                distill_update(self.agent, self.buffer.sample(td3.batch_size, self.rng).obs, self.teacher,
                               ft.fixed_point)
            else:
                critic_only = self.warm_critics and self.step <= ft.critic_warmup
                self.agent.update(self.buffer.sample(td3.batch_size, self.rng), critic_only=critic_only)

    def evaluate_and_save(self) -> None:
        loop, ft = self.run.loop, self.fine_tune
        actor = self.agent.actor
        actor.eval()
        seed0 = loop.seed + EVAL_SEED_OFFSET
        if ft is None:
            result = evaluate(actor, self.eval_env, loop.eval_episodes, seed0, loop.eval_max_steps)
        else:  # the integer actor's own returns: the engine on the netlist lisan-export writes
            engine = integer_engine(actor, ft.fixed_point, self.env_id)
            result = evaluate_policy(engine.act, self.eval_env, loop.eval_episodes, seed0, loop.eval_max_steps)
        saturation = output_saturation(actor, self.buffer.recent_obs(DEAD_SAMPLE))
        actor.train()
        wall = self.wall_offset + time.perf_counter() - self.start_time
        ckpt = actor_checkpoint(actor, self.env_id, self.step, loop.seed, result.mean,
                                fixed_point=None if ft is None else ft.fixed_point)
        self.best_return = record_evaluation(self.run_dir, self.history, ckpt, result, saturation,
                                             self.episodes, wall, self.best_return)


def record_evaluation(run_dir: Path, history: list[dict], ckpt: dict, result, saturation, episodes: int,
                      wall: float, best_return: float) -> float:
    """An evaluation into a run folder: its row appended to `history` and curve.csv, the checkpoint as
    latest.pt (and best.pt when it beats `best_return`). Returns the best return so far."""
    never, always, constant = (None,) * 3 if saturation is None else (round(x, 4) for x in saturation)
    step = ckpt["step"]
    history.append({
        "step": step, "episodes": episodes, "eval_return": result.mean,
        "eval_return_std": result.std, "eval_length": float(result.lengths.mean()),
        "wall_s": round(wall, 2), "steps_per_s": round(step / max(wall, 1e-9), 2),
        "out_never": never, "out_always": always, "out_constant": constant,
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
    ax.set_title(title)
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


def start_run(run_dir: str | Path, run: RunConfig, source: Source | None = None) -> Trainer:
    """A new run in `run_dir`; with `source` (and run.fine_tune), fixed-point fine-tuning of it."""
    run_dir = Path(run_dir)
    lock = lock_folder(run_dir) if run_dir.is_dir() else None  # a run in progress there is refused first
    if (run_dir / "resume.pt").exists() or (run_dir / "run.json").exists():
        raise RunExists(run_dir)
    trainer = Trainer(run_dir, run, source)  # bad names fail here, before anything is written
    trainer.folder_lock = lock or lock_folder(run_dir)
    if source is not None:
        teacher = actor_checkpoint(source.actor, trainer.env_id, source.step, run.loop.seed)
        save_torch_atomic(teacher, run_dir / TEACHER)
    write_text_atomic(run_dir / "run.json", json.dumps(trainer.run.to_dict(), indent=2))
    return trainer


def resume_run(run_dir: str | Path, total_steps: int | None = None) -> Trainer:
    """Continue the run in `run_dir` from its resume point (optionally with a new step budget)."""
    run_dir = Path(run_dir)
    if not (run_dir / "run.json").is_file():
        raise LisanError(f"{run_dir} holds no run (no run.json)")
    lock = lock_folder(run_dir)
    state_path = run_dir / "resume.pt"
    try:
        run = RunConfig.from_dict(json.loads((run_dir / "run.json").read_text()))
    except LisanError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError) as exc:  # bad JSON, missing or unknown fields
        first = shorten((str(exc).strip().splitlines() or [""])[0])
        raise LisanError(f"{run_dir / 'run.json'}: not a readable run configuration "
                         f"({type(exc).__name__}: {first})") from None
    if not state_path.exists() and (run_dir / "latest.pt").exists():
        # resume.pt is written at the first episode end after an evaluation. Killed before that, the run
        # starts again from step 0 (the same seed gives the same checkpoints again). A run that finished
        # without one has nothing to continue from, and starting over would replace its checkpoints.
        done = int(load_torch_file(run_dir / "latest.pt").get("step", 0))
        if done >= run.loop.total_steps and total_steps is not None and total_steps > done:
            raise LisanError(f"{run_dir} finished at step {done} without a resume point (resume.pt): nothing to "
                             "continue; start a new run in another folder")
    if total_steps is not None:
        run.loop.total_steps = total_steps
    trainer = Trainer(run_dir, run)
    if state_path.exists():
        state = load_torch_file(state_path, "training state")
        if state.get("format") != "lisan-train-state":
            raise LisanError(f"{state_path}: not a lisan-deploy training state")
        if state.get("group"):
            raise SeedOfGroup(run_dir, run_dir.parent)
        try:
            trainer.load_state_dict(state)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise LisanError(f"{state_path}: damaged training state "
                             f"({type(exc).__name__}: {shorten(str(exc), 100)})") from None
    trainer.folder_lock = lock
    # The checkpoints and curve may run ahead of resume.pt (it waits for an episode end): count them too.
    reached = max([trainer.step, *(int(h["step"]) for h in trainer.history)])
    if (run_dir / "latest.pt").exists():
        reached = max(reached, int(load_torch_file(run_dir / "latest.pt").get("step", 0)))
    trainer.trained_steps = reached
    if total_steps is not None:
        if total_steps < reached:
            raise TotalBelowTrained(total_steps, reached, run_dir)
        write_text_atomic(run_dir / "run.json", json.dumps(trainer.run.to_dict(), indent=2))
    return trainer
