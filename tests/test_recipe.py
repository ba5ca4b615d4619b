"""Training recipes (the paper's and PopSAN's code), the update schedule, and the output population's
silent / saturated shares recorded at each evaluation."""

import numpy as np
import pytest
import torch

from lisan_deploy.config import Coding, preset_config
from lisan_deploy.cli.train import build_parser, request, run_config
from lisan_deploy.training.evaluate import output_saturation
from lisan_deploy.training.actor import build_actor
from lisan_deploy.training.td3 import TD3Config
from lisan_deploy.training.run_folder import start_run
from lisan_deploy.training.train import LoopConfig, RunConfig


def config(*argv):
    return run_config(request(build_parser().parse_args(list(argv)), 0))


def test_popsan_recipe_is_its_code_schedule_with_poisson_coding_on_hopper_and_walker2d():
    run = config("--env", "hopper", "--preset", "popsan", "--recipe", "popsan")
    td3 = run.td3
    assert (td3.start_steps, td3.update_after, td3.update_every, td3.actor_lr, td3.critic_lr) == (
        10_000, 1_000, 50, 1e-4, 1e-3)
    assert run.actor.coding == "pop-poisson" and run.recipe == "popsan"
    assert config("--env", "walker2d", "--recipe", "popsan").actor.coding == "pop-poisson"
    assert config("--env", "halfcheetah", "--recipe", "popsan").actor.coding == "pop-det"
    assert config("--env", "ant", "--preset", "dan", "--recipe", "popsan").actor.architecture == "dan"


def test_flags_given_override_the_recipe():
    run = config("--env", "hopper", "--recipe", "popsan", "--coding", "pop-det", "--update-every", "1",
                 "--actor-lr", "3e-4")
    assert (run.actor.coding, run.td3.update_every, run.td3.actor_lr, run.td3.update_after) == (
        "pop-det", 1, 3e-4, 1000)


def test_the_paper_recipe_is_todays_default():
    run = config("--env", "hopper")
    # TD3's schedule, with a spiking actor's learning rate, its warm-up and the drive penalty
    # (docs/dead-outputs.md)
    assert run.td3 == TD3Config(actor_lr=1e-4, actor_lr_warmup=10_000, drive_penalty=1.0)
    assert run.td3.first_update == 10_000
    assert run.actor.coding == "pop-det"
    assert config("--env", "hopper", "--preset", "dan").td3 == TD3Config()  # the deep actor: TD3's own
    old = config("--env", "hopper", "--actor-lr-warmup", "0", "--actor-lr", "1e-3", "--drive-penalty", "0")
    assert old.td3 == TD3Config()  # the old behaviour, by flags


@pytest.mark.parametrize("after, every, expected", [
    # updates at steps >= first update that are multiples of `every`, once the buffer holds a batch (100):
    (None, 1, 300 - 150 + 1),            # steps 150..300, one each (today's schedule: from start_steps)
    (50, 10, 21 * 10),                   # steps 100, 110, ..., 300 (buffer full from 100), ten each
    (0, 50, 5 * 50),                     # steps 100, 150, 200, 250, 300
])
def test_update_schedule(tmp_path, after, every, expected):
    run = RunConfig(preset_config("dan", hidden=(16, 16)),
                    TD3Config(start_steps=150, update_after=after, update_every=every, critic_hidden=(16, 16),
                              buffer_size=1000),
                    LoopConfig(env="Pendulum-v1", total_steps=300, eval_every=300, eval_episodes=1, threads=1))
    trainer = start_run(tmp_path / "run", run)
    calls = []
    real = trainer.agent.update
    trainer.agent.update = lambda batch, **kw: calls.append(trainer.step) or real(batch, **kw)
    trainer.train(progress=False)
    assert len(calls) == expected
    assert min(calls) == (150 if after is None else 100)


def spiking_actor():
    cfg = preset_config("popsan", hidden=(8,), encoder_pop=4, decoder_pop=5).replace(obs_dim=3, act_dim=2)
    torch.manual_seed(0)
    return build_actor(cfg)


def test_output_saturation_counts_silent_and_always_firing_neurons():
    actor = spiking_actor()
    obs = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    out = actor.layers[-1]
    with torch.no_grad():
        out.ff.weight.zero_()
        out.ff.bias.copy_(torch.tensor([10.0] * 3 + [-10.0] * 5 + [0.3] * 2))  # 3 always, 5 never, 2 sometimes
    health = output_saturation(actor, obs)
    # a constant input current of 0.3 (< Vth 0.5) reaches 0.3 (1 + a) > 0.5 by t = 2: those fire, not always;
    # but with no weights every neuron's count is the same for every state: both actions are dead
    assert (health.never, health.always, health.constant, health.dead_actions) == (0.5, 0.3, 1.0, 2)
    with torch.no_grad():
        out.ff.weight[-2:] = torch.tensor([1.0, -1.0] * 4) * 0.3  # the two "sometimes" neurons hear the state
    health = output_saturation(actor, obs)
    # neurons 5-9 are the second action's population: it lives; the first action (neurons 0-4) is dead
    assert (health.constant, health.dead_actions, health.dead) == (0.8, 1, True)
    with torch.no_grad():
        out.ff.bias[0] = 0.3
        out.ff.weight[0] = torch.tensor([1.0, -1.0] * 4) * 0.3
    health = output_saturation(actor, obs)
    assert (health.constant, health.dead_actions, health.dead) == (0.7, 0, False)
    assert output_saturation(actor, obs[:0]) is None
    assert output_saturation(build_actor(preset_config("dan").replace(obs_dim=3, act_dim=2)), obs) is None


def test_output_saturation_leaves_the_random_generators_alone():
    actor = spiking_actor()
    actor.encoder.coding = Coding.POP_POISSON
    torch.manual_seed(5)
    before = torch.get_rng_state()
    output_saturation(actor, np.zeros((10, 3), np.float32))
    assert torch.equal(torch.get_rng_state(), before)
