"""`lisan-import popsan`: convert a PopSAN checkpoint (combra-lab/pop-spiking-deep-rl) into a lisan-deploy one.

PopSAN saves the actor's state dict (torch) and, separately, the observation statistics as a pickled
list [mean, var] of numpy arrays. The statistics are read from JSON ({"mean": [...], "var": [...]}) or
from that pickle through an unpickler that reconstructs numpy arrays and refuses everything else, so
a pickle that tries to import any other callable never runs it.
"""

from __future__ import annotations

import argparse
import io
import json
import pickle
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from . import HelpFormatter, command_parser, examples, run_main
from lisan_deploy.errors import LisanError

# What a pickled numpy array (or a list of them) needs, in numpy 1 and numpy 2 spellings.
ALLOWED_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
}


class NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise LisanError(f"refusing to unpickle {module}.{name}: only numpy arrays are accepted in statistics files")


def load_stats(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(mean, var) from a JSON file or a PopSAN pickle of [mean, var]."""
    path = Path(path)
    if not path.is_file():
        raise LisanError(f"statistics file not found: {path}")
    raw = path.read_bytes()
    if path.suffix == ".json":
        try:
            d = json.loads(raw)
            mean, var = d["mean"], d["var"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
            raise LisanError(f"{path}: expected JSON with 'mean' and 'var' lists") from None
    else:
        try:
            obj = NumpyOnlyUnpickler(io.BytesIO(raw)).load()
        except LisanError:
            raise
        except Exception as exc:  # a damaged pickle raises many types
            raise LisanError(f"{path}: not a readable statistics pickle ({type(exc).__name__})") from None
        if not (isinstance(obj, (list, tuple)) and len(obj) == 2):
            raise LisanError(f"{path}: expected a pickled list [mean, var]")
        mean, var = obj
    try:
        mean, var = np.asarray(mean, np.float32).ravel(), np.asarray(var, np.float32).ravel()
    except (TypeError, ValueError):
        raise LisanError(f"{path}: mean and var must be numeric vectors") from None
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var))):
        raise LisanError(f"{path}: mean and var must be finite (found NaN or infinity)")
    return mean, var


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "lisan-import",
        "Convert an actor trained elsewhere into a lisan-deploy checkpoint.",
        "lisan-import popsan actor_state_dict.pt --stats obs.json "
        "--env halfcheetah --out popsan.pt")
    sub = p.add_subparsers(dest="source", required=True)
    ps = sub.add_parser("popsan", help="PopSAN's public code (preset popsan-ref)",
                        description="Convert a PopSAN actor state dict and its observation statistics.",
                        epilog=examples("lisan-import popsan actor_state_dict.pt --stats obs.json "
                                        "--env halfcheetah --out popsan.pt"),
                        formatter_class=HelpFormatter)
    ps.add_argument("state_dict", help="PopSAN actor state dict (.pt), loaded with weights_only=True")
    ps.add_argument("--stats", required=True, help="observation statistics: JSON {mean, var} or PopSAN's pickle")
    ps.add_argument("--env", required=True, help="environment the actor was trained on (short name or Gymnasium id)")
    ps.add_argument("--act-limit", type=float, default=None, help="action limit (default: the environment's)")
    ps.add_argument("--out", required=True, help="output checkpoint (.pt)")
    ps.add_argument("--force", action="store_true",
                    help="overwrite an existing --out (an existing file is never replaced without it)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.force:  # before the work: the answer does not depend on the inputs
        from lisan_deploy.atomic import refuse_existing

        refuse_existing(args.out)
    from lisan_deploy.envs import continuous_action_space, make_env, resolve_env_id

    from lisan_deploy.training.checkpoint import actor_checkpoint, load_torch_file, save_torch_atomic
    from lisan_deploy.training.popsan_import import actor_from_popsan

    state = load_torch_file(args.state_dict, "PopSAN state dict")
    mean, var = load_stats(args.stats)
    env_id = resolve_env_id(args.env)
    env = make_env(env_id)
    _, env_limit = continuous_action_space(env)
    limit = args.act_limit if args.act_limit is not None else env_limit
    actor = actor_from_popsan(state, mean, var, limit)
    if actor.config.obs_dim != int(np.prod(env.observation_space.shape)):
        raise LisanError(f"the actor takes {actor.config.obs_dim} observations, {env_id} has "
                         f"{int(np.prod(env.observation_space.shape))}")
    save_torch_atomic(actor_checkpoint(actor, env_id, 0, -1), args.out)
    print(f"{args.out}: popsan-ref actor for {env_id} ({actor.config.obs_dim} -> {list(actor.config.hidden)} -> "
          f"{actor.config.act_dim})")
    return 0


def entry() -> int:
    return run_main("lisan-import", main)


if __name__ == "__main__":
    sys.exit(entry())
