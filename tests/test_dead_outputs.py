"""The dead output population: training/diagnostics.py's measurements against hand-built actors and
critics, and the actor learning-rate warm-up against its definition."""

import numpy as np
import pytest
import torch

from lisan_deploy.config import TD3Config, preset_config
from lisan_deploy.training.actor import build_actor
from lisan_deploy.training.diagnostics import actor_diagnostics


class LinearCritic(torch.nn.Module):
    """Q(s, a) = a . w: the same action gradient w for every state."""

    def __init__(self, w):
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor(w))

    def forward(self, obs, act, only_first=False):
        return (act @ self.w).unsqueeze(0)


def small_actor(**overrides):
    torch.manual_seed(0)
    cfg = preset_config("lisan", hidden=(16, 12), obs_dim=3, act_dim=2, act_limit=1.0, **overrides)
    return build_actor(cfg)


def observations(n=64):
    return np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32)


@pytest.mark.parametrize("bias,never,always", [(10.0, 0.0, 1.0), (-10.0, 1.0, 0.0)])
def test_a_saturated_or_silent_output_layer_is_dead(bias, never, always):
    """Output weights 0 and a bias of +-10: V(t) = I(t) >= 10 (fires at every step) or <= -10 (never):
    every output neuron's count is the same for every state, no voltage is in the window, the action is
    one action, and the rectangle passes no gradient to the output weights."""
    actor = small_actor(surrogate="rectangle")
    with torch.no_grad():
        actor.layers[-1].ff.weight.zero_()
        actor.layers[-1].ff.bias.fill_(bias)
    d = actor_diagnostics(actor, LinearCritic([1.0, -1.0]), observations())
    assert (d["out_never"], d["out_always"], d["out_constant"], d["out_dead_neurons"]) == (never, always, 1.0, 1.0)
    assert d["l3_in_window"] == 0.0 and d["l3_rate"] == always
    assert d["act_std"] == 0.0 and d["grad_out"] == 0.0
    assert d["dec_w_abs"] == pytest.approx(actor.decoder.weight.abs().mean().item())


def test_the_fast_sigmoid_passes_a_gradient_to_a_dead_output_layer():
    actor = small_actor(surrogate="fast-sigmoid")
    with torch.no_grad():
        actor.layers[-1].ff.weight.zero_()
        actor.layers[-1].ff.bias.fill_(10.0)
    d = actor_diagnostics(actor, LinearCritic([1.0, -1.0]), observations())
    assert d["out_constant"] == 1.0 and d["grad_out"] > 0


def test_the_critic_action_gradient_statistics_by_hand():
    """dQ/da = (2, -1) for every state: norm sqrt(5), agreement 1 in both dimensions; outward where the
    action's sign is that of the push: a_0 > 0 or a_1 < 0."""
    actor = small_actor()
    obs = observations()
    d = actor_diagnostics(actor, LinearCritic([2.0, -1.0]), obs)
    with torch.no_grad():
        a = actor(torch.as_tensor(obs)).numpy()
    assert d["dqda_norm"] == pytest.approx(5 ** 0.5, rel=1e-6)
    assert d["dqda_agreement"] == pytest.approx(1.0)
    assert d["dqda_outward"] == pytest.approx(np.mean([(a[:, 0] > 0).mean(), (a[:, 1] < 0).mean()]))
    assert d["act_std"] == pytest.approx(a.std(0, ddof=1).mean(), rel=1e-5)


def test_diagnostics_change_nothing_of_the_training_state():
    actor = small_actor(coding="pop-poisson")  # a Poisson encoder draws from torch's generator
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    rng = torch.get_rng_state()
    actor_diagnostics(actor, LinearCritic([1.0, 1.0]), observations())
    assert torch.equal(torch.get_rng_state(), rng)
    assert all(torch.equal(before[k], v) for k, v in actor.state_dict().items())
    assert all(p.grad is None for p in actor.parameters())


def test_actor_learning_rate_warmup_by_hand():
    cfg = TD3Config(actor_lr=1e-3, actor_lr_warmup=100)
    assert [cfg.actor_lr_at(u) for u in (1, 50, 100, 1000)] == [1e-5, 5e-4, 1e-3, 1e-3]
    assert TD3Config(actor_lr=1e-3).actor_lr_at(1) == 1e-3
    with pytest.raises(Exception, match="actor_lr_warmup must not be negative"):
        TD3Config(actor_lr_warmup=-1)


def test_the_first_actor_step_is_the_warmed_up_learning_rate():
    """Adam's first step moves every parameter with a gradient by lr (m/sqrt(v) = g/|g| after bias
    correction): with policy_delay 2 the first actor step comes at update 2, with lr 1e-3 * 2 / 100."""
    from lisan_deploy.training.buffer import Batch
    from lisan_deploy.training.td3 import TD3Agent

    actor = small_actor(coding="pop")
    agent = TD3Agent([actor], TD3Config(actor_lr=1e-3, actor_lr_warmup=100, batch_size=8, buffer_size=8))
    g = torch.Generator().manual_seed(1)
    batch = Batch(torch.randn(1, 8, 3, generator=g), torch.rand(1, 8, 2, generator=g) * 2 - 1,
                  torch.randn(1, 8, generator=g), torch.randn(1, 8, 3, generator=g), torch.zeros(1, 8))
    w = actor.decoder.bias.detach().clone()
    agent.update(batch)
    agent.update(batch)
    step = (agent.actor.member(0).decoder.bias.detach() - w).abs()
    torch.testing.assert_close(step, torch.full_like(step, 2e-5), rtol=1e-3, atol=0)
    assert agent.actor_opt.param_groups[0]["lr"] == pytest.approx(2e-5)


def test_the_actor_delay_trains_the_critics_alone_then_warms_the_actor_up():
    """actor_delay 4, warm-up 100, policy delay 2: updates 1-4 move the critic (and, at 2 and 4, its
    target) but neither actor; the first actor step is update 6, at lr 1e-3 * (6 - 4) / 100."""
    from lisan_deploy.training.buffer import Batch
    from lisan_deploy.training.td3 import TD3Agent

    cfg = TD3Config(actor_lr=1e-3, actor_lr_warmup=100, actor_delay=4, batch_size=8, buffer_size=8)
    assert [cfg.actor_learns_at(u) for u in (1, 4, 5)] == [False, False, True]
    assert [cfg.actor_lr_at(u) for u in (5, 6, 104)] == [1e-5, 2e-5, 1e-3]
    agent = TD3Agent([small_actor(coding="pop")], cfg)
    g = torch.Generator().manual_seed(1)
    batch = Batch(torch.randn(1, 8, 3, generator=g), torch.rand(1, 8, 2, generator=g) * 2 - 1,
                  torch.randn(1, 8, generator=g), torch.randn(1, 8, 3, generator=g), torch.zeros(1, 8))

    def snapshot():
        return [torch.cat([p.detach().flatten().clone() for p in net.parameters()])
                for net in (agent.actor.p, agent.actor_target.p, agent.critic, agent.critic_target)]

    before = snapshot()
    agent.update(batch)
    after_one = snapshot()
    assert [torch.equal(a, b) for a, b in zip(before, after_one)] == [True, True, False, True]
    for _ in range(3):
        agent.update(batch)
    after_four = snapshot()
    assert [torch.equal(a, b) for a, b in zip(before, after_four)] == [True, True, False, False]
    agent.update(batch)
    assert torch.equal(snapshot()[0], after_four[0])  # update 5: no actor step (policy delay)
    w = agent.actor.member(0).decoder.bias.detach().clone()
    agent.update(batch)
    step = (agent.actor.member(0).decoder.bias.detach() - w).abs()
    torch.testing.assert_close(step, torch.full_like(step, 2e-5), rtol=1e-3, atol=0)
    with pytest.raises(Exception, match="actor_delay must not be negative"):
        TD3Config(actor_delay=-1)


def test_drive_penalty_by_hand():
    """Vth 0.5, w 0.5: the band (0, 1) costs nothing, and outside it the squared distance to the band."""
    from lisan_deploy.training.actor import neuron_params
    from lisan_deploy.training.td3 import drive_penalty

    params = neuron_params(preset_config("lisan", obs_dim=3, act_dim=1))
    drive = torch.tensor([-0.5, 0.0, 0.5, 1.0, 1.5, 3.0])
    assert drive_penalty(drive, params).item() == pytest.approx((0.25 + 0.25 + 4.0) / 6)
    drive.requires_grad_(True)
    drive_penalty(drive, params).backward()
    torch.testing.assert_close(drive.grad, torch.tensor([-1.0, 0, 0, 0, 1.0, 4.0]) / 6)


@pytest.mark.parametrize("members", [1, 2])
def test_policy_and_drive_is_the_policy_and_the_output_layers_drive(members):
    """The action is the policy's bit for bit; the drive is the output layer's W x(t) + b on the spikes
    of the layer below, member by member."""
    from lisan_deploy.training.ensemble import EnsembleActor

    torch.manual_seed(2)
    actors = [build_actor(preset_config("lisan", hidden=(16, 16), obs_dim=3, act_dim=2)) for _ in range(members)]
    ensemble = EnsembleActor(actors)
    obs = torch.randn(members, 7, 3)
    action, drive = ensemble.policy_and_drive(obs)
    assert torch.equal(action, ensemble.policy(obs))
    for k, actor in enumerate(actors):
        x = actor.encoder(obs[k])
        for layer in actor.layers[:-1]:
            x = layer(x)
        torch.testing.assert_close(drive[:, 7 * k:7 * (k + 1)], actor.layers[-1].feedforward(x), rtol=1e-6, atol=1e-6)
        assert torch.equal(actor.policy_and_drive(obs[k])[0], actor.policy(obs[k]))


def test_the_drive_penalty_in_a_group_is_each_single_runs_bit_for_bit():
    """Two LISAN seeds batched in one TD3Agent against each alone, 6 updates with the drive penalty:
    every member's weights equal its single run's, and differ from training without the penalty."""
    from lisan_deploy.training.buffer import Batch
    from lisan_deploy.training.critic import TwinCritic
    from lisan_deploy.training.td3 import TD3Agent

    def parts(seed):
        torch.manual_seed(seed)
        return build_actor(preset_config("lisan", hidden=(12, 12), obs_dim=3, act_dim=2)), TwinCritic(3, 2, (16, 16))

    def agent(seeds, penalty):
        cfg = TD3Config(drive_penalty=penalty, batch_size=16, buffer_size=16, critic_hidden=(16, 16), actor_lr=1e-3)
        nets = [parts(s) for s in seeds]
        return TD3Agent([a for a, _ in nets], cfg, [c for _, c in nets],
                        generators=[torch.Generator().manual_seed(9 + s) for s in seeds])

    group, singles, plain = agent([0, 1], 1.0), [agent([0], 1.0), agent([1], 1.0)], agent([0], 0.0)
    g = torch.Generator().manual_seed(3)
    for _ in range(6):
        batches = [Batch(torch.randn(1, 16, 3, generator=g), torch.rand(1, 16, 2, generator=g) * 2 - 1,
                         torch.randn(1, 16, generator=g), torch.randn(1, 16, 3, generator=g), torch.zeros(1, 16))
                   for _ in range(2)]
        group.update(Batch(*(torch.cat([getattr(b, f) for b in batches]) for f in Batch.__dataclass_fields__)))
        for single, batch in zip(singles, batches):
            single.update(batch)
        plain.update(batches[0])
    for k, single in enumerate(singles):
        ours, theirs = group.actor.member(k).state_dict(), single.actor.member(0).state_dict()
        assert all(torch.equal(ours[n], theirs[n]) for n in theirs)
    without = plain.actor.member(0).state_dict()
    assert not all(torch.equal(without[n], t) for n, t in singles[0].actor.member(0).state_dict().items())


def test_poisson_anneal_schedule_by_hand():
    cfg = TD3Config(poisson_anneal=200)
    assert [cfg.poisson_share_at(u) for u in (0, 50, 199, 200, 5000)] == [1.0, 0.75, 0.005, 0.0, 0.0]
    assert TD3Config().poisson_share_at(0) == 0.0


def test_the_encoder_mixes_poisson_coding_only_in_training():
    """share 0, or eval mode: the deterministic encoder exactly; share 1 in training: Poisson spikes, whose
    mean count over many draws is T A (the deterministic count is floor(T A / theta))."""
    actor = small_actor(coding="pop-det")
    enc = actor.encoder
    a = torch.full((4000, 30), 0.3)
    det = enc.code(a)
    assert det.sum(0).unique().tolist() == [1.0]  # floor(5 * 0.3 / 0.999) = 1
    enc.poisson_share = 1.0
    torch.manual_seed(3)
    mixed = enc.code(a)
    assert not torch.equal(mixed, det)
    assert mixed.sum(0).mean().item() == pytest.approx(5 * 0.3, abs=0.01)
    enc.eval()
    assert torch.equal(enc.code(a), det)
    enc.train()
    enc.poisson_share = 0.25
    rows_poisson = ~(enc.code(a) == det).all(0).all(1)  # a Poisson row can equal the det one by chance
    assert 0.2 < rows_poisson.float().mean().item() <= 0.25 + 0.03


def test_td3_sets_the_poisson_share_of_actor_and_target_per_update():
    from lisan_deploy.training.buffer import Batch
    from lisan_deploy.training.td3 import TD3Agent

    actor = small_actor(coding="pop-det")
    agent = TD3Agent([actor], TD3Config(poisson_anneal=4, batch_size=8, buffer_size=8))
    g = torch.Generator().manual_seed(1)
    batch = Batch(torch.randn(1, 8, 3, generator=g), torch.rand(1, 8, 2, generator=g) * 2 - 1,
                  torch.randn(1, 8, generator=g), torch.randn(1, 8, 3, generator=g), torch.zeros(1, 8))
    shares = []
    for _ in range(5):
        agent.update(batch)
        shares.append((agent.actor.single_view().encoder.poisson_share,
                       agent.actor_target.single_view().encoder.poisson_share))
    assert shares == [(1.0, 1.0), (0.75, 0.75), (0.5, 0.5), (0.25, 0.25), (0.0, 0.0)]


@pytest.mark.parametrize("argv,fragment", [
    (["--surrogate", "triangle"], "surrogate must be one of rectangle, fast-sigmoid, not 'triangle'"),
    (["--preset", "dan", "--poisson-anneal", "100"], "poisson_anneal mixes Poisson coding into a pop-det"),
    (["--coding", "pop-poisson", "--poisson-anneal", "100"], "with pop-poisson coding"),
    (["--actor-lr-warmup", "-1"], "--actor-lr-warmup: must be at least 0"),
    (["--actor-delay", "-5"], "--actor-delay: must be at least 0"),
    (["--drive-penalty", "-1"], "drive_penalty must not be negative"),
    (["--preset", "dan", "--drive-penalty", "1"], "drive_penalty acts on a spiking actor's output layer"),
])
def test_bad_remedy_flags_are_one_line(tmp_path, argv, fragment):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.train", "--env", "Pendulum-v1", "--steps", "10",
                          "--out", str(tmp_path / "run"), *argv], capture_output=True, text=True)
    assert out.returncode != 0 and fragment in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("flag", ["--actor-lr-warmup", "--actor-delay", "--poisson-anneal", "--drive-penalty"])
def test_early_training_schedules_are_refused_with_fixed_point(tmp_path, flag):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.train", "--fixed-point", "8", "--init",
                          "examples/hopper-lisan/actor.pt", flag, "100", "--steps", "10",
                          "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert out.returncode != 0 and "do not apply" in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


class LinearTwinCritic(torch.nn.Module):
    """Q1 = Q2 = a . w: a critic whose action gradient is w for every state (TD3's first critic, nearly).
    It is set on the agent after its optimisers were built, so no update moves w."""

    def __init__(self, w):
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor(w))

    def forward(self, obs, act, only_first=False):
        """(B, .) inputs -> (2, B); members first, (K, B, .) -> (K, 2, B)."""
        q, n = act @ self.w, 1 if only_first else 2
        return q.unsqueeze(0).expand(n, -1) if act.dim() == 2 else q.unsqueeze(1).expand(-1, n, -1)


def output_after_a_coherent_critic(td3: TD3Config, updates: int = 2000, **actor):
    """docs/dead-outputs.md's mechanism in isolation: a LISAN actor of Hopper's sizes (hidden 64-64, the
    preset's other fields overridden by `actor`) after `updates` TD3 updates whose critic pushes every
    state's action the same way."""
    from lisan_deploy.training.buffer import Batch
    from lisan_deploy.training.td3 import TD3Agent

    torch.manual_seed(0)
    actor = build_actor(preset_config("lisan", hidden=(64, 64), obs_dim=11, act_dim=3, act_limit=1.0, **actor))
    agent = TD3Agent([actor], td3)
    agent.critic, agent.critic_target = LinearTwinCritic([1.0, -1.0, 1.0]), LinearTwinCritic([1.0, -1.0, 1.0])
    g = torch.Generator().manual_seed(0)
    for _ in range(updates):
        obs = torch.randn(1, td3.batch_size, 11, generator=g)
        agent.update(Batch(obs, torch.zeros(1, td3.batch_size, 3), torch.zeros(1, td3.batch_size), obs,
                           torch.zeros(1, td3.batch_size)))
    return actor_diagnostics(agent.actor.member(0), agent.critic, torch.randn(1000, 11, generator=g).numpy())


@pytest.mark.slow
def test_the_spiking_default_keeps_the_output_alive_under_a_coherent_critic():
    """With the paper's training (the rectangle surrogate, full actor lr 1e-4 from the first update)
    1,000 actor steps leave every output neuron with one spike count for every state: one action
    whatever the state. With the training defaults of a spiking actor (the actor lr warm-up and the
    drive penalty) the same updates leave every action alive."""
    from lisan_deploy.config import td3_defaults

    cfg = preset_config("lisan", obs_dim=11, act_dim=3)
    plain = output_after_a_coherent_critic(TD3Config(actor_lr=1e-4, buffer_size=100), surrogate="rectangle")
    assert plain["out_constant"] == 1.0 and plain["out_dead_actions"] == 3 and plain["act_std"] == 0.0
    remedied = output_after_a_coherent_critic(TD3Config(**td3_defaults(cfg), buffer_size=100))
    assert remedied["out_dead_actions"] == 0 and remedied["act_std"] > 0.01
