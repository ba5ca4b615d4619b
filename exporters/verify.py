"""Replay a closed-loop log through the float actor and measure how far the deployment drifts (`lisan-verify`).

The float reference is the actor checkpoint (torch) or an ONNX model whose outputs are `action` and
`spikes_<l>` per layer (the float ONNX of `lisan-export`, or any model of the same interface).
"""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import Callable

import numpy as np

from lisan_deploy.config import Architecture
from lisan_deploy.errors import LisanError, shorten
from lisan_deploy.runtime.raster import unpack_layer


def check_onnx_sizes(path: Path, session, netlist) -> None:
    """The ONNX model's input and output sizes (where static) against the netlist's, in one line."""
    inputs = {i.name: i.shape for i in session.get_inputs()}
    outputs = {o.name: o.shape for o in session.get_outputs()}
    want = {"obs": (inputs.get("obs"), [None, netlist.obs_dim]),
            "action": (outputs.get("action"), [None, netlist.act_dim])}
    for i, layer in enumerate(netlist.layers):
        want[f"spikes_{i}"] = (outputs.get(f"spikes_{i}"), [netlist.timesteps, None, layer.size])
    for name, (shape, expected) in want.items():
        if shape is None:
            raise LisanError(f"{path}: the ONNX model has no {name!r}")
        fixed = [d if isinstance(d, int) else None for d in shape]
        if len(fixed) != len(expected) or any(a is not None and b is not None and a != b
                                              for a, b in zip(fixed, expected)):
            raise LisanError(f"{path} does not match the log's netlist: {name!r} has shape {list(shape)}, "
                             f"the netlist needs {['batch' if d is None else d for d in expected]}")


def original_checkpoint(netlist, log_path: Path | None) -> str:
    """Where the checkpoint that `netlist` was exported from is, in words: its path where it lies where
    lisan-export and lisan-run put things by default (beside the netlist, whose default log folder is beside
    it too) and its content matches, else the file name the netlist records."""
    from lisan_deploy.provenance import file_sha256

    name = netlist.provenance.get("checkpoint")
    if not name:
        return "the checkpoint the netlist records"
    if log_path is not None:
        log_path = Path(log_path).resolve()
        for folder in (log_path.parent.parent, log_path.parent):
            candidate = folder / name
            if candidate.is_file() and file_sha256(candidate) == netlist.provenance.get("checkpoint_sha256"):
                return str(candidate)
    return f"a file named {name} (not found beside the log or its netlist)"


class NotTheExportedCheckpoint(LisanError):
    """The reference checkpoint is not the one the netlist was exported from (its content differs)."""


class FloatReference:
    """obs (B, obs_dim) -> (action (B, A), [spikes (T, B, N) per layer]). `kind` names what it is, for the
    report's columns: "float" or "bit-true" (a checkpoint, float or fixed-point), "integer ONNX" or "ONNX"."""

    def __init__(self, path: Path, netlist, any_checkpoint: bool = False, log_path: Path | None = None):
        self.path = path
        if path.suffix == ".onnx":
            import onnxruntime as ort

            try:
                self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            except Exception as exc:
                raise LisanError(f"{path}: not a loadable ONNX model "
                                 f"({shorten(str(exc).splitlines()[0], 100)})") from None
            names = {o.name for o in self.session.get_outputs()}
            self.outputs = ["action", *[f"spikes_{i}" for i in range(len(netlist.layers))]]
            if not set(self.outputs) <= names:
                raise LisanError(f"{path}: the ONNX model needs outputs {', '.join(self.outputs)}")
            check_onnx_sizes(path, self.session, netlist)
            self.actor = self.fixed_point = None
            integer = "action_int" in names or \
                self.session.get_modelmeta().custom_metadata_map.get("format") == "lisan-integer-onnx"
            self.kind = "integer ONNX" if integer else "ONNX"
        else:
            from lisan_deploy.training.checkpoint import checkpoint_fixed_point, load_actor

            from lisan_deploy.provenance import file_sha256

            self.actor, ckpt = load_actor(path)
            # A fixed-point checkpoint is compared as what it was trained as: its bit-true forward.
            self.fixed_point = checkpoint_fixed_point(ckpt, path)
            self.kind = "float" if self.fixed_point is None else "bit-true"
            exported_from = netlist.provenance.get("checkpoint_sha256")
            given = file_sha256(path) if exported_from else None
            if not any_checkpoint and exported_from and given != exported_from:
                original = original_checkpoint(netlist, log_path)
                raise NotTheExportedCheckpoint(f"{path} is not the checkpoint the log's netlist was exported from: "
                                 f"{path.resolve()} (sha256 {given[:12]}, train step {ckpt.get('step', '?')}) "
                                 f"against {original} (sha256 {exported_from[:12]}, train step "
                                 f"{netlist.provenance.get('train_step', '?')})")
            cfg = self.actor.config
            if cfg.architecture is not Architecture.SPIKING:
                raise LisanError(f"{path}: a {cfg.preset} actor has no spikes to compare")
            sizes = [layer.size for layer in netlist.layers]
            if (cfg.obs_dim, cfg.act_dim, list(cfg.spiking_sizes), cfg.timesteps) != (
                    netlist.obs_dim, netlist.act_dim, sizes, netlist.timesteps):
                raise LisanError(f"{path} does not match the log's netlist "
                                 f"(sizes {cfg.obs_dim}->{list(cfg.spiking_sizes)}"
                                 f"->{cfg.act_dim}, T={cfg.timesteps}; netlist {netlist.obs_dim}->{sizes}->"
                                 f"{netlist.act_dim}, T={netlist.timesteps})")
        self.netlist = netlist

    def __call__(self, obs: np.ndarray):
        if self.actor is None:
            out = self.session.run(self.outputs, {"obs": obs.astype(np.float32)})
            return out[0], [np.asarray(s) for s in out[1:]]
        import torch

        actor = self.actor
        if self.fixed_point is not None:
            from lisan_deploy.training.bit_true import BitTrueActor

            actor = BitTrueActor(actor, self.fixed_point)
        with torch.no_grad():
            tr = actor.trace(torch.as_tensor(obs, dtype=torch.float32))
        return tr["action"].numpy(), [s.numpy() for s in tr["spikes"]]

    def policy(self):
        return lambda o: self(o[None])[0][0]


def reference_steps(netlist, reference: FloatReference, k: int, logged_steps: int) -> slice:
    """The logged steps that layer k's reference raster covers. All of them, but where a xylo-v2
    netlist meets a reference without Xylo's delays (a float checkpoint: the bit-true xylo forward has
    them, as the engine): block k runs k steps late there, the feed-forward carried by recurrent weights,
    and its steps k .. k + T stand against the reference's T (as the export's own table aligns them)."""
    if netlist.is_xylo and reference.kind == "float":
        return slice(k, k + netlist.timesteps)
    return slice(0, logged_steps)


def verify(log, reference: FloatReference, chunk: int = 512, progress=None) -> dict:
    """Replays the log's observations through the reference, `chunk` at a time; `progress(n)` is called
    with the number of steps of each chunk done."""
    steps, spikes = log.topic("/step"), log.topic("/spikes")
    n = min(len(steps), len(spikes))
    if n == 0:
        raise LisanError(f"{log.path}: the log holds no steps to verify")
    obs = np.asarray([m["obs"] for m in steps[:n]], np.float32)
    logged_action = np.asarray([m["action"] for m in steps[:n]], np.float32)
    layer_names = [layer.name for layer in reference.netlist.layers]
    by_name = [{e["name"]: e for e in m["layers"]} for m in spikes[:n]]
    agree = {name: None for name in layer_names}
    rate_int = {name: 0.0 for name in layer_names}
    rate_float = {name: 0.0 for name in layer_names}
    float_actions = []
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        action, rasters = reference(obs[start:stop])
        float_actions.append(action)
        for k, (name, raster) in enumerate(zip(layer_names, rasters)):
            logged = np.stack([unpack_layer(b[name]) for b in by_name[start:stop]], axis=1)  # (steps, B, N)
            logged = logged[reference_steps(reference.netlist, reference, k, len(logged))]
            f = (np.asarray(raster) > 0.5)  # a spike count above 0 is a spike, as the log's bits say
            if logged.shape != f.shape:
                raise LisanError(f"layer {name}: the log holds {logged.shape[0]} steps of {logged.shape[2]} "
                                 f"neurons, the reference {f.shape[0]} of {f.shape[2]}")
            step_agreement = (logged == f).mean(axis=2).sum(axis=1)
            agree[name] = step_agreement if agree[name] is None else agree[name] + step_agreement
            rate_int[name] += logged.mean() * (stop - start)
            rate_float[name] += f.mean() * (stop - start)
        if progress is not None:
            progress(stop - start)
    float_actions = np.concatenate(float_actions)
    err = np.abs(float_actions - logged_action)
    layers = [{"layer": name, "agreement": float(agree[name].sum() / (n * len(agree[name]))),
               "agreement_per_timestep": (agree[name] / n).round(6).tolist(),
               "rate_int": rate_int[name] / n, "rate_float": rate_float[name] / n} for name in layer_names]
    return {"steps": n, "layers": layers, "action_error_mean": float(err.mean()), "action_error_max": float(err.max()),
            "float_actions": float_actions, "logged_actions": logged_action, "obs": obs}


PLOT_STEPS = 400  # steps of the action trace drawn by --plot


def plot_report(report: dict, log, path: str, reference: "FloatReference", min_agreement: float | None = None,
                closed_loop: dict | None = None) -> None:
    """Actions of the log against the reference's (episodes marked), one step's rasters of the first layer
    (fixed point and reference), and spike agreement per layer against a threshold line (the
    --min-spike-agreement checked, else 95 %), under one title."""
    from lisan_deploy.plotting import pyplot, save_figure

    plt = pyplot()

    shown = min(len(report["float_actions"]), PLOT_STEPS)  # a longer trace is a solid band, not a plot
    fa, la = report["float_actions"][:shown], report["logged_actions"][:shown]
    against = Path(reference.path).name if getattr(reference, "path", None) is not None else "the float actor"
    fig = plt.figure(figsize=(11, 7.5))
    ax = fig.add_subplot(2, 1, 1)
    for j in range(fa.shape[1]):
        line, = ax.plot(la[:, j], lw=0.9, label=f"action {j}, fixed point (log)")
        ax.plot(fa[:, j], lw=0.9, ls="--", color=line.get_color(), label=f"action {j}, {against}")
    steps = log.topic("/step")[:len(fa)]
    for k in range(1, len(steps)):
        if steps[k]["episode"] != steps[k - 1]["episode"]:
            ax.axvline(k, color="0.35", lw=0.8, ls=":")
    ax.set_xlabel(f"logged step (the first {shown} of {report['steps']}, episodes in order; dotted lines: "
                  "episode boundaries)")
    ax.set_ylabel("action (env units)")
    ax.set_title(f"actions: mean |error| {report['action_error_mean']:.4f}, max {report['action_error_max']:.4f}",
                 fontsize=9)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.35 * (hi - lo))  # headroom: the legend above the lines
    ax.legend(fontsize=7, ncol=fa.shape[1], loc="upper right")
    step = min(len(fa) // 2, len(log.topic("/spikes")) - 1)
    entry = log.topic("/spikes")[step]
    name = report["layers"][0]["layer"]
    logged = unpack_layer({e["name"]: e for e in entry["layers"]}[name])
    ref = reference(report["obs"][step:step + 1])[1][0][:, 0]
    for k, (raster, what) in enumerate(((logged, "fixed point (log)"), (np.asarray(ref) > 0.5, against))):
        axr = fig.add_subplot(2, 3, 4 + k)
        axr.imshow(raster, aspect="auto", interpolation="nearest", cmap="Greys", vmin=0, vmax=1)
        axr.set_title(f"{name} spikes at step {step}: {what}", fontsize=9)
        axr.set_xlabel(f"neuron of {name} (black: spike)")
        axr.set_ylabel("timestep")
    ax4 = fig.add_subplot(2, 3, 6)
    names = [r["layer"] for r in report["layers"]]
    values = [100 * r["agreement"] for r in report["layers"]]
    threshold = 100 * (0.95 if min_agreement is None else min_agreement)
    bars = ax4.bar(names, values, color="tab:blue", label="spike agreement")
    for b, v in zip(bars, values):
        ax4.annotate(f"{v:.2f}%", (b.get_x() + b.get_width() / 2, v), xytext=(0, 2), textcoords="offset points",
                     ha="center", fontsize=7)
    ax4.axhline(threshold, color="tab:red", ls="--", lw=1, label=f"threshold {threshold:g} %")
    low = min(min(values), threshold)
    ax4.set_ylim(max(0.0, low - max(2.0, 0.25 * (100 - low))), 100.8)
    ax4.set_xlabel("layer")
    ax4.set_ylabel("spike agreement (%)")
    ax4.set_title("every spike of every timestep", fontsize=9)
    ax4.legend(fontsize=7, loc="lower right")
    title = f"lisan-verify: {Path(str(log.path)).name} ({report['steps']} steps) against {against}"
    if closed_loop:  # --closed-loop: the returns of both sides on the log's seeds
        title += (f"\nclosed loop over {closed_loop['episodes']} seeds: "
                  f"fixed point {closed_loop['deployed_mean']:.1f}, "
                  f"reference {closed_loop['reference_mean']:.1f} ({100 * closed_loop['ratio']:.1f} %), catastrophic "
                  f"episodes {closed_loop['deployed_catastrophes']} vs {closed_loop['reference_catastrophes']}")
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path, dpi=110)


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass


def no_bars(**_):
    """A progress-bar factory (tqdm's keywords: total, unit, desc) that draws nothing."""
    return nullcontext(_NoBar())


def verify_run(log, against: str | Path, any_checkpoint: bool = False, closed_loop: bool = False,
               bars: Callable = no_bars) -> tuple[dict, dict, FloatReference]:
    """Replay `log` (a `RunLog` of lisan-run) through the float model at `against` (an actor checkpoint
    or an ONNX model): spike agreement per layer and timestep, rates and action error; with
    `closed_loop`, also the reference's returns on the log's seeds. Returns the JSON-ready report, the
    replay's arrays (for `plot_report`) and the reference. `bars(total=, unit=, desc=)`: a progress bar
    (tqdm-like context manager) per stage."""
    from lisan_deploy.netlist import Netlist

    doc, chash = log.checked_netlist()
    try:
        netlist = Netlist.from_dict(doc)
    except LisanError as exc:
        raise LisanError(f"{log.path}: attached netlist: {exc}") from None
    ref_path = Path(against)
    if not ref_path.is_file():
        raise LisanError(f"float model not found: {ref_path}")
    reference = FloatReference(ref_path, netlist, any_checkpoint, log_path=Path(log.path))
    steps = min(len(log.topic("/step")), len(log.topic("/spikes")))
    with bars(total=steps, unit="step", desc=f"replaying through {ref_path.name}") as bar:
        replay = verify(log, reference, progress=bar.update)
    out = {"log": str(log.path), "against": str(ref_path), "reference": reference.kind, "netlist_content_hash": chash,
           "complete_log": log.complete, "steps": replay["steps"], "layers": replay["layers"],
           "action_error_mean": replay["action_error_mean"], "action_error_max": replay["action_error_max"]}
    if closed_loop:
        out.update(closed_loop_returns(log, netlist, reference, bars))
    return out, replay, reference


def closed_loop_returns(log, netlist, reference: FloatReference, bars: Callable = no_bars) -> dict:
    """The reference's returns on the seeds of the log's episodes, paired with the logged returns."""
    from lisan_deploy.rollout import episode_returns
    from lisan_deploy.stats import compare_returns

    episodes = log.topic("/episode")
    seeds = [e["seed"] for e in episodes]
    max_steps = int(log.run_metadata.get("max_steps", 1000))
    env_id = log.run_metadata.get("env_id", netlist.provenance["env_id"])
    with bars(total=len(seeds), unit="episode", desc=f"closed loop, {reference.path.name}") as bar:
        float_returns = episode_returns(reference.policy(), env_id, seeds, max_steps,
                                        on_episode=lambda *_: bar.update(1))
    out = {"closed_loop": [{"seed": s, "logged_return": e["return"], "float_return": float(r)}
                           for s, e, r in zip(seeds, episodes, float_returns)]}
    if episodes:
        out["closed_loop_statistics"] = compare_returns([e["return"] for e in episodes], float_returns)
    return out


def threshold_failures(out: dict, min_spike_agreement: float | None = None,
                       max_action_error: float | None = None) -> list[str]:
    """One line per violated threshold: the worst layer's spike agreement (a fraction), the mean action error."""
    failures = []
    worst = min(out["layers"], key=lambda r: r["agreement"])
    if min_spike_agreement is not None and worst["agreement"] < min_spike_agreement:
        failures.append(f"spike agreement of {worst['layer']} {worst['agreement']:.4f} "
                        f"({100 * worst['agreement']:.2f} %) "
                        f"< {min_spike_agreement:g} ({100 * min_spike_agreement:g} %)")
    if max_action_error is not None and out["action_error_mean"] > max_action_error:
        failures.append(f"mean action error {out['action_error_mean']:.4f} > {max_action_error}")
    return failures


def format_verification(out: dict) -> str:
    """The report as a table: per layer agreement and rates (the log's and the reference's), action error,
    closed-loop returns."""
    from lisan_deploy.stats import format_comparison

    kind = out["reference"]
    lines = [f"{out['log']}: {out['steps']} steps against {Path(out['against']).name} "
             f"(netlist {out['netlist_content_hash'][:19]})"]
    # The columns are named after what they compare: the log's spikes (the deployed netlist's) and the
    # reference's, a float or bit-true actor or an ONNX model.
    ref_col = f"rate {kind}"
    w = max(11, len(ref_col) + 2)
    lines.append(f"{'layer':<10}{'agreement':>11}{'rate log':>10}{ref_col:>{w}}   per timestep")
    for r in out["layers"]:
        per_t = " ".join(f"{100 * a:.2f}" for a in r["agreement_per_timestep"])
        lines.append(f"{r['layer']:<10}{100 * r['agreement']:>10.2f}%{r['rate_int']:>10.4f}{r['rate_float']:>{w}.4f}"
                     f"   {per_t}")
    lines.append(f"action error: mean {out['action_error_mean']:.5f}, max {out['action_error_max']:.5f}")
    for c in out.get("closed_loop", []):
        lines.append(f"seed {c['seed']}: logged (fixed point) return {c['logged_return']:.1f}, {kind} return "
                     f"{c['float_return']:.1f}")
    if "closed_loop_statistics" in out:
        lines.append(format_comparison(out["closed_loop_statistics"], "fixed point", kind))
    return "\n".join(lines)
