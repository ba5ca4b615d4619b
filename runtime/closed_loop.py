"""Closed-loop episodes of a fixed-point actor in a Gymnasium task, with optional MCAP logging."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from lisan_deploy.energy import stage_energy_pj
from lisan_deploy.synops import count_per_sample, projections

from .raster import encode_spikes


@dataclass
class EpisodeSummary:
    episode: int
    seed: int
    ret: float
    length: int
    terminated: bool
    spikes: int
    synops: int
    macs: int
    energy_nj: float

    @property
    def spikes_per_action(self) -> float:
        return self.spikes / max(self.length, 1)

    @property
    def synops_per_action(self) -> float:
        return self.synops / max(self.length, 1)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["return"] = d.pop("ret")
        d.update(spikes_per_action=self.spikes_per_action, synops_per_action=self.synops_per_action)
        return d


def step_counts(netlist, result, energy_model: dict, rows: list[dict] | None = None) -> dict:
    """SynOps, MACs, spikes per layer and energy of one inference (batch 1)."""
    per_stage = count_per_sample(netlist, result.encoder, result.spikes, rows)
    synops = int(sum(c["synops"][0] for c in per_stage.values()))
    macs = int(sum(c["macs"][0] for c in per_stage.values()))
    energy = sum(stage_energy_pj({k: float(v[0]) for k, v in c.items()}, energy_model, stage)
                 for stage, c in per_stage.items())
    counts = {"encoder": int(per_stage["encoder"]["spikes"][0])}
    counts.update({layer.name: int(per_stage[layer.name]["spikes"][0]) for layer in netlist.layers})
    return {"synops": synops, "macs": macs, "energy_pj": float(energy), "counts": counts}


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C between two steps: `summaries` are the episodes finished before it, `step` the steps done
    in the episode it cut short."""

    def __init__(self, summaries: list, episode: int, step: int):
        super().__init__(f"interrupted at step {step} of episode {episode}")
        self.summaries, self.episode, self.step = summaries, episode, step


def run_episodes(backend, env, seeds, max_steps: int, energy_model: dict, logger=None, progress=None,
                 stop_requested=None, episode_done=None):
    """Run one episode per seed; returns a list of EpisodeSummary. `logger`: a runtime.mcap_log.RunLogger.

    `progress(1)` is called after every step, `episode_done(steps)` after every finished episode (with
    its length: a bar over steps moves to the episode's end when it terminates early).

    `stop_requested()` is polled between steps; when it turns true the run raises RunInterrupted (a
    KeyboardInterrupt carrying the finished episodes) there, never inside a write, so the caller can
    report them and finish the log cleanly.
    """
    netlist = backend.netlist
    dt_ns = int(round(getattr(env.unwrapped, "dt", 0.01) * 1e9))
    clock = 0  # simulated time across episodes, in steps
    summaries = []
    names = ["encoder", *[layer.name for layer in netlist.layers]]
    rows = projections(netlist)
    for episode, seed in enumerate(seeds):
        obs, _ = env.reset(seed=int(seed))
        total = 0.0
        spikes = synops = macs = 0
        energy_pj = 0.0
        terminated = False
        steps = 0
        while steps < max_steps:
            result = backend.run(obs[None])
            action = result.action[0]
            next_obs, reward, terminated, truncated, _ = env.step(action)
            truncated = truncated or steps + 1 >= max_steps
            c = step_counts(netlist, result, energy_model, rows)
            spikes += sum(c["counts"][n] for n in names[1:])
            synops += c["synops"]
            macs += c["macs"]
            energy_pj += c["energy_pj"]
            total += float(reward)
            if logger is not None:
                t = clock * dt_ns
                logger.write("/step", t, {
                    "episode": episode, "step": steps, "obs": obs.tolist(), "obs_int": result.obs_int[0].tolist(),
                    "action": action.tolist(), "action_int": result.action_int[0].tolist(), "reward": float(reward),
                    "terminated": bool(terminated), "truncated": bool(truncated)})
                rasters = [result.encoder[:, 0]] + [s[:, 0] for s in result.spikes]
                logger.write("/spikes", t, {
                    "episode": episode, "step": steps,
                    "layers": [{"name": n, "timesteps": int(r.shape[0]), "neurons": int(r.shape[1]),
                                "bits": encode_spikes(r), "count": c["counts"][n]}
                               for n, r in zip(names, rasters) if n != "encoder" or not netlist.encoder.coding.graded],
                    "counts": c["counts"], "synops": c["synops"], "macs": c["macs"],
                    "energy_pj": round(c["energy_pj"], 3)})
            obs = next_obs
            steps += 1
            clock += 1
            if progress is not None:
                progress(1)
            if terminated or truncated:
                break
            if stop_requested is not None and stop_requested():
                raise RunInterrupted(summaries, episode, steps)
        summary = EpisodeSummary(episode, int(seed), total, steps, bool(terminated), spikes, synops, macs,
                                 energy_pj / 1000.0)
        if logger is not None:
            logger.write("/episode", clock * dt_ns, dict(summary.to_dict(), energy_model=energy_model["name"]))
        summaries.append(summary)
        if episode_done is not None:
            episode_done(steps)
        if stop_requested is not None and stop_requested() and episode + 1 < len(seeds):
            raise RunInterrupted(summaries, episode + 1, 0)
    return summaries
