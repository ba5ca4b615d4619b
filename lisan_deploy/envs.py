"""Environment names: short names for the MuJoCo tasks of the paper, full Gymnasium ids as they are."""

from __future__ import annotations

from .errors import LisanError

SHORT_NAMES = {
    "hopper": "Hopper-v5",
    "halfcheetah": "HalfCheetah-v5",
    "walker2d": "Walker2d-v5",
    "ant": "Ant-v5",
}


def resolve_env_id(name: str) -> str:
    """Map a short name (`hopper`) or a registered Gymnasium id (`Hopper-v5`) to a Gymnasium id."""
    import gymnasium as gym

    if name.lower() in SHORT_NAMES:
        return SHORT_NAMES[name.lower()]
    if name in gym.registry:
        return name
    choices = ", ".join(SHORT_NAMES)
    raise LisanError(f"unknown environment {name!r}: use one of {choices} or a Gymnasium id such as Hopper-v5")


# Gymnasium's HalfCheetah-v5 model sets `settotalmass`, which MuJoCo's compiler reports as deprecated on every
# compile: a warning about Gymnasium's XML that a user cannot act on, printed by every HalfCheetah command. It
# is dropped while an environment is made; every other MuJoCo warning is reported as MuJoCo itself does.
SILENCED_MUJOCO_WARNING = "compiler attribute 'settotalmass' is deprecated"


def _mujoco_warning(message: str) -> None:
    import sys

    if message.startswith(SILENCED_MUJOCO_WARNING):
        return
    import mujoco

    config = mujoco.MjLogConfig.get()  # where MuJoCo's default handler would write (cli.quiet_mujoco_log: no file)
    if config.logto_file:
        mujoco.mju_writeLog("WARNING", message)
    if config.logto_console:
        print(f"WARNING: {message}\n", file=sys.stderr, flush=True)


def _make(env_id: str, **kwargs):
    import gymnasium as gym

    try:
        import mujoco
    except ImportError:  # a Gymnasium task without MuJoCo
        return gym.make(env_id, **kwargs)
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(_mujoco_warning)
    try:
        return gym.make(env_id, **kwargs)
    finally:
        mujoco.set_mju_user_warning(previous)


def make_env(name: str, seed: int | None = None, max_episode_steps: int | None = None):
    """Create the environment; with `seed`, its first reset and its action space are seeded. MuJoCo's warning
    that HalfCheetah's model uses the deprecated `settotalmass` is silenced (SILENCED_MUJOCO_WARNING)."""
    env_id = resolve_env_id(name)
    kwargs = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    env = _make(env_id, **kwargs)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


def continuous_action_space(env) -> tuple[int, float]:
    """(action size, action limit) of a Box action space symmetric around zero, else a one-line error."""
    import numpy as np

    space = env.action_space
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or high is None or not np.issubdtype(space.dtype, np.floating):
        name = env.spec.id if env.spec is not None else "this environment"
        raise LisanError(f"{name} has a {type(space).__name__} action space: the actors need continuous (Box) actions")
    if not np.allclose(low, -high) or not np.all(np.isfinite(high)):
        raise LisanError("the environment's action space is not bounded symmetrically around zero")
    return int(np.prod(space.shape)), float(high.max())
