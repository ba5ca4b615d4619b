"""K seeds of one configuration trained in one process (`lisan-train --seeds 0-9`).

The seeds' actors and critics are ensembles (ensemble.py) updated together (ensemble_td3.py); each
seed keeps everything else of a single run: its environment (first reset with its seed), replay
buffer, numpy generator (random actions, exploration noise, sampling), target-noise generator,
observation statistics, evaluations, checkpoints and learning curve. Seed k of a group computes what
a single run of seed k computes, operation for operation, except where batching changes rounding
(the critics' one-column last layer and, for Poisson or uniform coding, the order of the encoders'
random draws): with the default coding, a group of one seed is bit-identical to the single run.

Layout: the group directory holds group.json (the seeds and the commit point of resume.pt) and one
run directory per seed, s<seed>/, exactly as a single run writes it (run.json, latest.pt, best.pt,
curve.csv, curve.png, resume.pt).

Resume: the seeds step in lockstep, so their episodes end at different steps; a resume point is written
right after each evaluation, mid-episode for most seeds. Each seed's resume.pt stores the generator
state its environment had at its last reset and the actions taken since: replaying them on a fresh
environment restores the episode exactly (the environments are deterministic given their generator).
The K files are committed together: all written as resume-next.pt, then group.json records their step
(the commit), then each is renamed to resume.pt; a load finishes an interrupted commit or discards
an uncommitted one.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from lisan_deploy.atomic import lock_folder, make_folder, write_text_atomic
from lisan_deploy.envs import make_env, resolve_env_id
from lisan_deploy.errors import LisanError, shorten

from .actor import build_actor
from .buffer import Batch, ReplayBuffer
from .checkpoint import actor_checkpoint, load_torch_file, save_torch_atomic
from .critic import TwinCritic
from .denormals import flushed_denormals, start_workers_flushed
from .ensemble import EnsembleActor, EnsembleCritic
from .ensemble_td3 import EnsembleTD3Agent
from .evaluate import DEAD_SAMPLE, evaluate, output_saturation
from .train import (EVAL_SEED_OFFSET, OBSERVE_EVERY, RunConfig, RunExists, TotalBelowTrained, complete_actor_config,
                    record_evaluation, write_curve_plot)

GROUP_FILE = "group.json"
NEXT = "resume-next.pt"


@dataclass
class Seat:
    """One seed of the group: everything a single run has besides its networks."""

    seed: int
    run_dir: Path
    env: object
    eval_env: object
    rng: np.random.Generator
    buffer: ReplayBuffer
    noise: torch.Generator
    obs: np.ndarray | None = None
    episodes: int = 0
    history: list = field(default_factory=list)
    best_return: float = -np.inf
    reset_state: dict | None = None  # the environment generator's state before this episode's reset
    actions: list = field(default_factory=list)  # this episode's actions so far


def seed_dir(group_dir: Path, seed: int) -> Path:
    return group_dir / f"s{seed}"


class GroupTrainer:
    def __init__(self, group_dir: str | Path, run: RunConfig, seeds: list[int]):
        if run.fine_tune is not None:
            raise LisanError("a seed group trains new runs; fixed-point fine-tuning takes one actor at a time")
        self.group_dir, self.run, self.seeds = Path(group_dir), run, list(seeds)
        loop = run.loop
        if loop.threads:
            torch.set_num_threads(loop.threads)
        start_workers_flushed()
        self.env_id = resolve_env_id(loop.env)
        actors, critics, self.seats = [], [], []
        for seed in self.seeds:
            # As Trainer.__init__ does for one seed: the same draws in the same order.
            torch.manual_seed(seed)
            env = make_env(self.env_id, seed=seed)
            run.actor = complete_actor_config(run.actor, env)
            actors.append(build_actor(run.actor))
            critics.append(TwinCritic(run.actor.obs_dim, run.actor.act_dim, run.td3.critic_hidden))
            noise = torch.Generator()
            noise.set_state(torch.get_rng_state())  # where the single run's global generator is now
            self.seats.append(Seat(seed, seed_dir(self.group_dir, seed), env, make_env(self.env_id),
                                   np.random.default_rng(seed),
                                   ReplayBuffer(run.actor.obs_dim, run.actor.act_dim, run.td3.buffer_size), noise))
        self.agent = EnsembleTD3Agent(EnsembleActor(actors), EnsembleCritic(critics), run.td3,
                                      generators=[s.noise for s in self.seats])
        self.step = 0
        self.wall_offset = 0.0
        self.resume_step = None
        self.observer = None
        self.folder_lock = None  # the open lock file of group_dir while this trainer may write it
        self.trained_steps = 0  # the steps the group had trained when it was opened

    def seed_run(self, seat: Seat) -> RunConfig:
        return replace(self.run, loop=replace(self.run.loop, seed=seat.seed))

    # -- the loop -----------------------------------------------------------------------------------
    def reset_env(self, k: int) -> None:
        seat = self.seats[k]
        seat.reset_state = seat.env.unwrapped.np_random.bit_generator.state
        seat.actions = []
        seat.obs, _ = seat.env.reset()
        self.agent.actor.norms[k].update(seat.obs)

    def select_actions(self) -> np.ndarray:
        limit, act_dim = self.run.actor.act_limit, self.run.actor.act_dim
        if self.step < self.run.td3.start_steps:
            return np.stack([s.rng.uniform(-limit, limit, act_dim).astype(np.float32) for s in self.seats])
        obs = torch.as_tensor(np.stack([s.obs for s in self.seats]), dtype=torch.float32).unsqueeze(1)
        with torch.no_grad():
            actions = self.agent.actor(obs)[:, 0].numpy()
        return np.stack([np.clip(a + s.rng.normal(0.0, self.run.td3.expl_noise * limit, act_dim), -limit, limit)
                         .astype(np.float32) for a, s in zip(actions, self.seats)])

    def train(self, progress: bool = True) -> None:
        from tqdm import tqdm

        loop = self.run.loop
        self.start_time = time.perf_counter()
        bar = tqdm(total=loop.total_steps, initial=self.step, disable=not progress, unit="step",
                   dynamic_ncols=True, mininterval=1.0,
                   desc=f"{self.run.actor.preset} {self.env_id} x{len(self.seeds)} seeds")
        if self.step == 0:
            for k in range(len(self.seats)):
                self.reset_env(k)
        try:
            while self.step < loop.total_steps:
                actions = self.select_actions()
                ended = []
                for k, (seat, action) in enumerate(zip(self.seats, actions)):
                    next_obs, reward, terminated, truncated, _ = seat.env.step(action)
                    seat.buffer.add(seat.obs, action, reward, next_obs, terminated)
                    self.agent.actor.norms[k].update(next_obs)
                    seat.obs = next_obs
                    seat.actions.append(action)
                    if terminated or truncated:
                        ended.append(k)
                self.step += 1
                self.learn()
                if self.step % loop.eval_every == 0 or self.step == loop.total_steps:
                    self.evaluate_and_save()
                    bar.set_postfix(self.progress_fields())
                bar.update(1)
                for k in ended:
                    self.seats[k].episodes += 1
                    self.reset_env(k)
                if self.step % loop.eval_every == 0 and self.step < loop.total_steps:
                    self.save_resume_point()
                if self.observer is not None and self.step % OBSERVE_EVERY == 0:
                    self.observer(self)
        except KeyboardInterrupt:
            bar.close()
            import sys

            where = "no resume point yet: --resume starts again from step 0" if self.resume_step is None else \
                f"--resume continues from step {self.resume_step}"
            print(f"lisan-train: interrupted at step {self.step}; {where}", file=sys.stderr)
            raise
        bar.close()
        for seat in self.seats:
            write_curve_plot(seat.history, seat.run_dir / "curve.png",
                             f"{self.run.actor.preset} on {self.env_id}, seed {seat.seed}")
        self.close()

    def close(self) -> None:
        """Give up the group folder (its lock): another process may resume it from now on."""
        if self.folder_lock is not None:
            self.folder_lock.close()
            self.folder_lock = None

    def progress_fields(self) -> dict:
        last = [s.history[-1]["eval_return"] for s in self.seats]
        return {"eval mean": f"{np.mean(last):.1f}", "min": f"{min(last):.1f}", "max": f"{max(last):.1f}"}

    def learn(self) -> None:
        td3 = self.run.td3
        if self.seats[0].buffer.size < td3.batch_size:
            return
        if self.step >= td3.first_update and self.step % td3.update_every == 0:
            with flushed_denormals():
                for _ in range(td3.update_every):
                    self.agent.update(stack_batches([s.buffer.sample(td3.batch_size, s.rng) for s in self.seats]))

    def evaluate_and_save(self) -> None:
        loop = self.run.loop
        wall = self.wall_offset + time.perf_counter() - self.start_time
        for k, seat in enumerate(self.seats):
            actor = self.agent.actor.member(k)
            actor.eval()
            result = evaluate(actor, seat.eval_env, loop.eval_episodes, seat.seed + EVAL_SEED_OFFSET,
                              loop.eval_max_steps)
            saturation = output_saturation(actor, seat.buffer.recent_obs(DEAD_SAMPLE))
            ckpt = actor_checkpoint(actor, self.env_id, self.step, seat.seed, result.mean)
            seat.best_return = record_evaluation(seat.run_dir, seat.history, ckpt, result, saturation,
                                                 seat.episodes, wall, seat.best_return)
        if self.observer is not None:
            self.observer(self)

    # -- resume points ------------------------------------------------------------------------------
    def member_tensors(self, k: int) -> dict:
        """Member k's slice of every network and optimiser tensor (actor rows k, critic rows 2k, 2k+1)."""
        a, c = slice(k, k + 1), slice(2 * k, 2 * k + 2)
        agent = self.agent
        out = {f"actor/{n}": p.detach()[a].clone() for n, p in agent.actor.p.items()}
        out |= {f"actor_target/{n}": p.detach()[a].clone() for n, p in agent.actor_target.p.items()}
        out |= {f"critic/{n}": p.detach()[c].clone() for n, p in agent.critic.named_parameters()}
        out |= {f"critic_target/{n}": p.detach()[c].clone() for n, p in agent.critic_target.named_parameters()}
        out |= {f"norm/{n}": b.clone() for n, b in agent.actor.norms[k].named_buffers()}
        for name, opt, rows in (("actor_opt", agent.actor_opt, a), ("critic_opt", agent.critic_opt, c)):
            for i, state in opt.state_dict()["state"].items():
                for key, value in state.items():
                    out[f"{name}/{i}/{key}"] = value.clone() if value.dim() == 0 else value[rows].clone()
        return out

    def seat_state(self, k: int) -> dict:
        seat = self.seats[k]
        return {
            "format": "lisan-train-state", "version": 1,
            "group": {"seeds": self.seeds, "index": k},
            "run": self.seed_run(seat).to_dict(),
            "tensors": self.member_tensors(k),
            "updates": self.agent.updates,
            "buffer": seat.buffer.state_dict(),
            "step": self.step, "episodes": seat.episodes,
            "history": json.dumps(seat.history), "best_return": seat.best_return,
            "wall_s": self.wall_offset + (time.perf_counter() - self.start_time),
            "rng": json.dumps(seat.rng.bit_generator.state),
            "episode_reset_state": json.dumps(seat.reset_state),
            "episode_actions": torch.from_numpy(np.array(seat.actions, np.float32).reshape(-1, self.run.actor.act_dim)),
            "noise_rng": seat.noise.get_state(),
            "torch_rng": torch.get_rng_state(),
        }

    def save_resume_point(self) -> None:
        for k, seat in enumerate(self.seats):
            save_torch_atomic(self.seat_state(k), seat.run_dir / NEXT)
        write_group_file(self.group_dir, self.run, self.seeds, resume_step=self.step)  # the commit
        for seat in self.seats:
            (seat.run_dir / NEXT).replace(seat.run_dir / "resume.pt")
        self.resume_step = self.step

    def load_seats(self, states: list[dict]) -> None:
        agent = self.agent
        join = lambda key: torch.cat([s["tensors"][key] for s in states])  # noqa: E731
        with torch.no_grad():
            for prefix, module in (("actor", agent.actor.p), ("actor_target", agent.actor_target.p)):
                for n, p in module.items():
                    p.copy_(join(f"{prefix}/{n}"))
            for prefix, module in (("critic", agent.critic), ("critic_target", agent.critic_target)):
                for n, p in module.named_parameters():
                    p.copy_(join(f"{prefix}/{n}"))
            for k, s in enumerate(states):
                for n, b in agent.actor.norms[k].named_buffers():
                    b.copy_(s["tensors"][f"norm/{n}"])
        for name, opt in (("actor_opt", agent.actor_opt), ("critic_opt", agent.critic_opt)):
            sd = opt.state_dict()
            keys = {tuple(k.split("/")[1:]) for k in states[0]["tensors"] if k.startswith(name + "/")}
            for i, key in keys:
                first = states[0]["tensors"][f"{name}/{i}/{key}"]
                sd["state"].setdefault(int(i), {})[key] = first if first.dim() == 0 else join(f"{name}/{i}/{key}")
            opt.load_state_dict(sd)
        agent.updates = states[0]["updates"]
        self.step = states[0]["step"]
        self.resume_step = self.step
        self.wall_offset = states[0]["wall_s"]
        torch.set_rng_state(states[0]["torch_rng"])
        for k, (seat, s) in enumerate(zip(self.seats, states)):
            seat.buffer.load_state_dict(s["buffer"])
            seat.episodes, seat.best_return = s["episodes"], s["best_return"]
            seat.history = json.loads(s["history"])
            seat.rng.bit_generator.state = json.loads(s["rng"])
            seat.noise.set_state(s["noise_rng"])
            # The episode in progress: its reset from the saved generator state, then its actions.
            seat.reset_state = json.loads(s["episode_reset_state"])
            seat.env.unwrapped.np_random.bit_generator.state = seat.reset_state
            seat.obs, _ = seat.env.reset()
            seat.actions = [a for a in s["episode_actions"].numpy()]
            for action in seat.actions:
                seat.obs, *_ = seat.env.step(action)


def stack_batches(batches: list[Batch]) -> Batch:
    """K seeds' batches as one with a leading members axis (one seed: a view, no copy)."""
    if len(batches) == 1:
        return Batch(*(getattr(batches[0], f).unsqueeze(0) for f in ReplayBuffer.FIELDS))
    return Batch(*(torch.stack([getattr(b, f) for b in batches]) for f in ReplayBuffer.FIELDS))


def write_group_file(group_dir: Path, run: RunConfig, seeds: list[int], resume_step: int | None = None) -> None:
    write_text_atomic(group_dir / GROUP_FILE, json.dumps(
        {"format": "lisan-train-group", "version": 1, "seeds": seeds, "run": run.to_dict(),
         "resume_step": resume_step}, indent=2) + "\n")


def is_group(run_dir: str | Path) -> bool:
    return (Path(run_dir) / GROUP_FILE).is_file()


def start_group(group_dir: str | Path, run: RunConfig, seeds: list[int]) -> GroupTrainer:
    group_dir = Path(group_dir)
    lock = lock_folder(group_dir) if group_dir.is_dir() else None  # a group in progress there is refused first
    if (group_dir / GROUP_FILE).exists() or (group_dir / "run.json").exists():
        raise RunExists(group_dir)
    trainer = GroupTrainer(group_dir, run, seeds)  # bad names fail here, before anything is written
    trainer.folder_lock = lock or lock_folder(group_dir)
    write_group_file(group_dir, trainer.run, seeds)
    for seat in trainer.seats:
        make_folder(seat.run_dir)
        write_text_atomic(seat.run_dir / "run.json", json.dumps(trainer.seed_run(seat).to_dict(), indent=2))
    return trainer


def resume_group(group_dir: str | Path, total_steps: int | None = None) -> GroupTrainer:
    group_dir = Path(group_dir)
    lock = lock_folder(group_dir)
    try:
        meta = json.loads((group_dir / GROUP_FILE).read_text())
        run = RunConfig.from_dict(meta["run"])
        seeds = [int(s) for s in meta["seeds"]]
    except LisanError:
        raise
    except (ValueError, KeyError, TypeError) as exc:
        raise LisanError(f"{group_dir / GROUP_FILE}: not a readable group ({shorten(str(exc), 100)})") from None
    committed = meta.get("resume_step")
    if total_steps is not None:
        run.loop.total_steps = total_steps
    trainer = GroupTrainer(group_dir, run, seeds)
    trainer.folder_lock = lock
    if committed is None:
        return trainer  # killed before its first resume point: from step 0 again (its runs' steps count 0)
    states = []
    for seat in trainer.seats:
        nxt, path = seat.run_dir / NEXT, seat.run_dir / "resume.pt"
        if nxt.exists():
            if int(load_torch_file(nxt, "training state")["step"]) == committed:
                nxt.replace(path)  # finish the interrupted commit
            else:
                nxt.unlink()  # written after the commit point: not part of any resume point
        state = load_torch_file(path, "training state")
        if state.get("step") != committed or state.get("group", {}).get("seeds") != seeds:
            raise LisanError(f"{path}: not the group's resume point (step {state.get('step')}, group at {committed})")
        states.append(state)
    trainer.load_seats(states)
    # The seeds' checkpoints and curves run ahead of the resume point after its last evaluation: count them.
    reached = max(trainer.step, *(int(h["step"]) for s in trainer.seats for h in s.history),
                  *(int(load_torch_file(s.run_dir / "latest.pt").get("step", 0)) for s in trainer.seats
                    if (s.run_dir / "latest.pt").exists()))
    trainer.trained_steps = reached
    if total_steps is not None:
        if total_steps < reached:
            raise TotalBelowTrained(total_steps, reached, group_dir)
        write_group_file(group_dir, trainer.run, seeds, resume_step=committed)
        for seat in trainer.seats:
            write_text_atomic(seat.run_dir / "run.json", json.dumps(trainer.seed_run(seat).to_dict(), indent=2))
    return trainer
