"""The plots read without help: a title naming what was plotted, labelled axes with units, legends;
inspect.png marks episode boundaries and keeps equal firing-rate lines visible; energy.png names the netlist;
verify.png labels its rasters' axes and draws agreement bars against a threshold line on a range that shows them."""


import pytest

from _lisan_run_common import logged_runs, run_all

PLOTS = ("inspect.png", "energy.png", "verify.png")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    runs = logged_runs(tmp_path_factory)
    d = tmp_path_factory.mktemp("plots")
    res = run_all({
        "inspect": ("lisan-inspect", runs.numpy, "--plot", d / "inspect.png"),
        "energy": ("lisan-energy", runs.ex.netlist, "--log", runs.numpy, "--plot", d / "energy.png"),
        "verify": ("lisan-verify", runs.numpy, "--against", runs.ex.ckpt, "--plot", d / "verify.png"),
    }, cwd=d)
    return runs, d, res


@pytest.fixture
def figures(monkeypatch):
    """Capture the figures the plot functions save, instead of only their PNG bytes."""
    import lisan_deploy.plotting as plotting

    saved = []
    real = plotting.save_figure

    def keep(fig, path, dpi=110):
        fig.canvas.draw()
        saved.append(fig)
        real(fig, path, dpi)

    monkeypatch.setattr(plotting, "save_figure", keep)
    return saved


def test_the_commands_write_pngs(made):
    _, d, res = made
    for name, r in res.items():
        assert r.returncode == 0, (name, r.stderr)
    for png in PLOTS:
        data = (d / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, png


def labelled(ax) -> None:
    assert ax.get_ylabel(), ax
    assert ax.get_xlabel() or ax.get_shared_x_axes().get_siblings(ax) != [ax], ax


def test_inspect_plot(made, figures, tmp_path):
    from lisan_deploy.cli.inspect import plot_log
    from lisan_deploy.runtime.mcap_read import read_run_log

    runs, _, _ = made
    plot_log(read_run_log(runs.numpy), str(tmp_path / "i.png"))
    fig, = figures
    title = fig._suptitle.get_text()
    assert "numpy.mcap" in title and "hopper.int8.netlist.json" in title and "2 episode(s)" in title, title
    actions, rewards, rates = fig.axes
    assert "(env units)" in actions.get_ylabel() and rewards.get_ylabel() == "reward per step"
    assert "spikes / neuron / timestep" in rates.get_ylabel() and rates.get_xlabel() == "simulated time (s)"
    # one boundary (two episodes) on every panel
    for ax in fig.axes:
        assert sum(1 for line in ax.lines if list(line.get_xdata()) == [line.get_xdata()[0]] * 2) == 1
    rate_lines = [line for line in rates.lines if line.get_label() in ("hidden1", "hidden2", "output")]
    assert len(rate_lines) == 3 and rates.get_legend() is not None
    styles = {(line.get_linestyle(), line.get_linewidth()) for line in rate_lines}
    assert len(styles) == 3  # an equal rate never hides one line under another of the same look
    assert actions.get_legend() is not None
    assert any("return" in t.get_text() for t in actions.texts)


def test_energy_plot_names_the_netlist(made, figures, tmp_path):

    from lisan_deploy.cli import energy as energy_cli

    runs, _, _ = made
    energy_cli.main([str(runs.ex.netlist), "--log", str(runs.numpy), "--plot", str(tmp_path / "e.png"), "--quiet"])
    fig, = figures
    assert "hopper.int8.netlist.json" in fig._suptitle.get_text() and "measured" in fig._suptitle.get_text()
    bars, synops = fig.axes
    assert bars.get_ylabel() == "energy per inference (nJ)" and bars.get_legend() is not None
    assert "horowitz45-int" in bars.get_title()
    assert synops.get_xlabel() and synops.get_ylabel() == "SynOps per action"


def test_verify_plot(made, figures, tmp_path):
    from lisan_deploy.cli import verify

    runs, _, _ = made
    assert verify.main([str(runs.numpy), "--against", str(runs.ex.ckpt), "--plot", str(tmp_path / "v.png"),
                        "--json"]) == 0
    fig, = figures
    title = fig._suptitle.get_text()
    assert "numpy.mcap" in title and "hopper.pt" in title, title
    actions, raster_int, raster_float, agreement = fig.axes
    for ax in (raster_int, raster_float):
        assert "neuron" in ax.get_xlabel() and ax.get_ylabel() == "timestep" and ax.get_title()
    assert actions.get_xlabel() and "(env units)" in actions.get_ylabel()
    assert sum(1 for line in actions.lines if line.get_linestyle() == ":") == 1  # two episodes, one boundary
    thresholds = [line for line in agreement.lines if "threshold" in line.get_label()]
    assert len(thresholds) == 1 and agreement.get_legend() is not None
    low, high = agreement.get_ylim()
    heights = [p.get_height() for p in agreement.patches]
    assert len(heights) == 3 and all(low < h <= high for h in heights) and 100 <= high <= 101
    assert low < thresholds[0].get_ydata()[0] < high
    assert agreement.get_ylabel() == "spike agreement (%)" and agreement.get_xlabel() == "layer"


def test_inspect_plot_of_many_episodes_shows_returns_as_bars_and_one_episode_in_detail(made, figures, tmp_path):
    from _lisan_run_common import run
    from lisan_deploy.cli.inspect import DETAIL_STEPS, plot_log
    from lisan_deploy.runtime.mcap_read import read_run_log

    runs, _, _ = made
    log_path = tmp_path / "many.mcap"
    res = run("lisan-run", runs.ex.netlist, "--env", "hopper", "--episodes", 6, "--max-steps", 30, "--log", log_path,
              "--quiet", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    plot_log(read_run_log(log_path), str(tmp_path / "many.png"))
    fig, = figures
    assert "6 episodes, mean return" in fig._suptitle.get_text()
    bars, actions, rewards, rates = fig.axes
    assert len(bars.patches) == 6 and bars.get_ylabel() == "episode return" and bars.get_xlabel() == "episode seed"
    assert "return of each of 6 episodes" in bars.get_title()
    assert actions.get_title().startswith("episode ") and "(env units)" in actions.get_ylabel()
    assert rewards.get_ylabel() == "reward per step" and "spikes / neuron / timestep" in rates.get_ylabel()
    assert rates.get_xlabel() == "simulated time since the episode's start (s)"
    shown = {len(line.get_xdata()) for line in actions.lines}
    assert shown and max(shown) <= min(DETAIL_STEPS, 30)  # one episode's steps, not every episode's
    assert not any(t.get_text().startswith("ep ") for t in actions.texts)  # no per-episode labels to overprint


def test_a_learning_curves_long_title_stays_inside_the_figure(figures, tmp_path):
    from lisan_deploy.training.train import write_curve_plot

    title = "lisan-xylo on Hopper-v5, fine-tuned at 8 bits (distill; integer actor), seed 12"
    history = [{"step": s, "eval_return": r, "eval_return_std": 10.0} for s, r in ((0, 5.0), (5000, 9.0))]
    write_curve_plot(history, tmp_path / "curve.png", title)
    (fig,) = figures
    shown = fig.axes[0].title
    assert shown.get_text().replace("\n", " ") == title
    box, width = shown.get_window_extent(), fig.bbox.width
    assert 0 <= box.x0 and box.x1 <= width, (box, width)
