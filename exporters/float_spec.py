"""Re-exports for lisan_deploy/cli/export.py, which imports these names from here. Their homes: the
readers of a torch actor are training/actor_spec.py, the float specification lisan_deploy/float_spec.py."""

from lisan_deploy.training.actor_spec import mlp_spec_from_actor, spec_from_actor  # noqa: F401
