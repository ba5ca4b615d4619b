"""A package's Python API loaded on first use (PEP 562).

A package whose API pulls in torch or onnx would otherwise load them for every import of any of its
modules, a command-line tool's parser included (`--help`, `--version` and a bad flag then cost seconds).
"""

from __future__ import annotations

import importlib
import sys
from typing import Callable


def lazy_api(package: str, api: dict[str, str]) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """The module `__getattr__` and `__dir__` of `package`, whose public names `api` maps to the
    module that defines each (relative to `package`, ".actor", or absolute). A name is imported once,
    then cached in the package."""

    def __getattr__(name: str):
        if name not in api:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(api[name], package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(api))

    return __getattr__, __dir__
