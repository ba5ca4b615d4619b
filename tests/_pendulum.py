"""Small Pendulum-v1 training runs shared by tests/test_train.py and tests/test_fine_tune.py: a run's
configuration, the weights of its latest checkpoint, and the check that two sets of weights are equal."""

import torch

from lisan_deploy.config import preset_config
from lisan_deploy.training.checkpoint import load_actor
from lisan_deploy.training.td3 import TD3Config
from lisan_deploy.training.train import LoopConfig, RunConfig


def pendulum_run(preset="dan", total=2000, start=300, eval_every=400, episodes=1, seed=0, hidden=(32, 32),
                 critic=(32, 32), buffer=10_000, **actor_kw):
    return RunConfig(
        preset_config(preset, hidden=hidden, **actor_kw),
        TD3Config(start_steps=start, critic_hidden=critic, buffer_size=buffer),
        LoopConfig(env="Pendulum-v1", total_steps=total, seed=seed, eval_every=eval_every, eval_episodes=episodes,
                   eval_max_steps=200, threads=1),
    )


def weights(run_dir):
    actor, ckpt = load_actor(run_dir / "latest.pt")
    return actor.state_dict(), ckpt


def assert_same_weights(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
