"""The paper's figures from a sweep (Fig. 4: learning curves; Fig. 5: input codings) and Fig. 2, the
dynamics of LIF against LISN neurons, which needs no training.

Fig. 2 runs the equations of training/neurons.py (the ones the actors train with) over a long input,
with no reset between actions, for a sinusoidal drive:

    I(t) = a I(t-1) + x(t)
    LIF  (hard reset):          V(t) = b V(t-1) (1 - O(t-1)) + I(t)
    LISN (soft reset, lateral): V(t) = b (V(t-1) - Vth O(t-1)) + I(t) + sum_j W_N[i, j] O_j(t-1)
    O(t) = [V(t) > Vth]

with four neighbouring LISN neurons coupled by W_N ~ N(0, 0.05) (zero diagonal), as in the paper.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lisan_deploy.fixedpoint.reset import Reset
from lisan_deploy.plotting import pyplot, save_figure

from .results import Group


def simulate(drive: np.ndarray, lateral: np.ndarray | None, reset: Reset, current_decay: float = 0.5,
             voltage_decay: float = 0.5, threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Spikes and voltages (T, N) of N neurons under the input `drive` (T, N), in the operation order of
    training/neurons.py (its Python loops), so that float64 results agree with it bit for bit."""
    T, N = drive.shape
    spikes, volts = np.zeros((T, N)), np.zeros((T, N))
    current = drive[0].copy()
    volts[0] = current
    spikes[0] = volts[0] > threshold
    for t in range(1, T):
        current = current * current_decay + drive[t]
        if reset.zeroes_voltage:
            v = volts[t - 1] * voltage_decay * (1.0 - spikes[t - 1]) + current
        else:
            v = (volts[t - 1] - threshold * spikes[t - 1]) * voltage_decay + current
        if lateral is not None:
            v = v + spikes[t - 1] @ lateral.T
        volts[t] = v
        spikes[t] = v > threshold
    return spikes, volts


def fig2_inputs(steps: int = 200, neurons: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The sinusoidal drive (the same for every neuron) and W_N ~ N(0, 0.05) with a zero diagonal."""
    t = np.arange(steps)
    drive = 0.15 + 0.15 * np.sin(2 * np.pi * t / 50.0)
    lateral = np.random.default_rng(seed).normal(0.0, 0.05, (neurons, neurons))
    np.fill_diagonal(lateral, 0.0)
    return np.repeat(drive[:, None], neurons, axis=1), lateral


def neuron_figure(path: str | Path, steps: int = 200, seed: int = 0) -> None:
    drive, lateral = fig2_inputs(steps, seed=seed)
    lif_spikes, lif_volts = simulate(drive[:, :1], None, Reset.HARD)
    lisn_spikes, lisn_volts = simulate(drive, lateral, Reset.SOFT)
    plt = pyplot()
    n = lisn_volts.shape[1]
    fig, axes = plt.subplots(2 + n, 1, figsize=(8, 3 + 1.3 * n), sharex=True,
                             gridspec_kw={"height_ratios": [1, 2] + [1] * n})
    lisn_axes = axes[2:]
    t = np.arange(steps)
    axes[0].plot(t, drive[:, 0], color="k")
    axes[0].set_ylabel("input x(t)")
    axes[0].set_title("Fig. 2: LIF (hard reset) against LISN (soft reset, lateral W_N ~ N(0, 0.05)); "
                      "a = b = 0.5, Vth = 0.5", fontsize=9)
    axes[1].plot(t, lif_volts[:, 0], label="LIF membrane voltage")
    axes[1].axhline(0.5, color="gray", ls="--", lw=0.8, label="threshold Vth")
    axes[1].plot(t[lif_spikes[:, 0] > 0], np.full(int(lif_spikes[:, 0].sum()), 1.1), "|", color="C3", ms=8,
                 label="LIF spikes")
    axes[1].set_ylabel("LIF voltage V(t)\n(dimensionless)", fontsize=8)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the panel, off the spikes
    for i, ax in enumerate(lisn_axes):  # a panel of its own per LISN neuron: each with its voltage scale
        ax.plot(t, lisn_volts[:, i], lw=0.9, color=f"C{i}", label=f"LISN {i + 1} membrane voltage")
        fired = lisn_spikes[:, i] > 0
        top = max(1.1, float(lisn_volts[:, i].max()) + 0.1)
        ax.plot(t[fired], np.full(int(fired.sum()), top), "|", color=f"C{i}", ms=6, label="spikes")
        ax.axhline(0.5, color="gray", ls="--", lw=0.6, label="threshold Vth")
        ax.set_ylim(min(0.0, float(lisn_volts[:, i].min())) - 0.05, top + 0.15)
        ax.set_ylabel(f"LISN {i + 1}\nvoltage V(t)", fontsize=8)
        ax.tick_params(labelsize=7)
        if i == 0:
            ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    lisn_axes[-1].set_xlabel("timestep t")
    save_figure(fig, path)


def _band(ax, group: Group, label: str, color) -> None:
    steps, table = group.common()
    mean, std = table.mean(axis=0), table.std(axis=0)
    n = len(group.curves)
    ax.plot(steps, mean, label=f"{label} ({n} seed{'' if n == 1 else 's'})", color=color, lw=1.2)
    ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2)


def _steps_axis(ax) -> None:
    """Environment steps in thousands on the x axis (`100k`), not six-digit tick labels."""
    from matplotlib.ticker import FuncFormatter

    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if v else "0"))


def _label_panel(ax, title: str) -> None:
    ax.set_title(title, fontsize=9)
    _steps_axis(ax)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (mean over seeds ± std)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


FEW_MODELS = 4  # up to this many models share an environment's panel; more get a panel each (small multiples)


def curves_figure(groups: list[Group], path: str | Path, title: str) -> None:
    """Fig. 4: one panel per environment, one curve per model (mean over seeds with a +- std band); where an
    environment has more than FEW_MODELS models, small multiples instead: a panel per model on that
    environment (its band, the other models' means in grey behind it, one y range for the environment)."""
    envs = list(dict.fromkeys(g.env for g in groups))
    models = list(dict.fromkeys(g.model for g in groups))
    per_env = {env: [g for g in groups if g.env == env] for env in envs}
    plt = pyplot()
    if max(len(v) for v in per_env.values()) <= FEW_MODELS:
        fig, axes = plt.subplots(1, len(envs), figsize=(6.5 * len(envs), 4.8), squeeze=False)
        for ax, env in zip(axes[0], envs):
            for g in per_env[env]:
                _band(ax, g, g.model, f"C{models.index(g.model) % 10}")
            _label_panel(ax, f"{title}: {env}")
        save_figure(fig, path)
        return
    cols = min(4, max(len(v) for v in per_env.values()))
    rows = [(env, members[i:i + cols]) for env, members in per_env.items() for i in range(0, len(members), cols)]
    fig, axes = plt.subplots(len(rows), cols, figsize=(4.2 * cols, 3.3 * len(rows)), squeeze=False)
    for r, (env, members) in enumerate(rows):
        lo, hi = _env_range(per_env[env])
        for c in range(cols):
            ax = axes[r][c]
            if c >= len(members):
                ax.set_axis_off()
                continue
            g = members[c]
            for other in per_env[env]:
                if other is not g:
                    steps, table = other.common()
                    ax.plot(steps, table.mean(axis=0), color="0.75", lw=0.8, zorder=1)
            _band(ax, g, g.model, f"C{models.index(g.model) % 10}")
            ax.plot([], [], color="0.75", lw=0.8, label="the other models (means)")
            ax.set_ylim(lo, hi)
            ax.set_title(f"{g.model} on {env}", fontsize=9)
            _steps_axis(ax)
            ax.set_xlabel("environment steps", fontsize=8)
            ax.set_ylabel("evaluation return\n(mean over seeds ± std)", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6, loc="upper left")
    fig.suptitle(f"{title}: one panel per model", fontsize=10)
    save_figure(fig, path)


def _env_range(members: list[Group]) -> tuple[float, float]:
    """One y range for every panel of an environment: its bands' extremes, with a margin."""
    lo, hi = np.inf, -np.inf
    for g in members:
        _, table = g.common()
        if table.size:
            mean, std = table.mean(axis=0), table.std(axis=0)
            lo, hi = min(lo, float((mean - std).min())), max(hi, float((mean + std).max()))
    if not np.isfinite(lo):
        return 0.0, 1.0
    margin = 0.05 * (hi - lo or 1.0)
    return lo - margin, hi + margin


def coding_groups(groups: list[Group]) -> dict[tuple[str, str], list[Group]]:
    """(env, model without its coding) -> the groups that differ only in their input coding, whether a
    coding axis or the preset's own coding set it."""
    by = {}
    for g in groups:
        if g.coding is not None:
            rest = ",".join([g.preset, *(f"{k}={v}" for k, v in g.axes.items() if k != "coding")])
            by.setdefault((g.env, rest), []).append(g)
    return {k: v for k, v in by.items() if len({g.coding for g in v}) > 1}


def codings_figure(groups: list[Group], path: str | Path) -> bool:
    """Fig. 5: for each environment and model with a coding axis, one curve per input coding."""
    panels = coding_groups(groups)
    if not panels:
        return False
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    for ax, ((env, rest), members) in zip(axes[0], panels.items()):
        for i, g in enumerate(members):
            _band(ax, g, f"coding {g.coding}", f"C{i}")
        _label_panel(ax, f"Input codings: {rest} on {env}")
    save_figure(fig, path)
    return True
