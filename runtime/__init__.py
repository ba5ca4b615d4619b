"""The deployment runtime: a pure-numpy fixed-point interpreter of lisan-netlists (no torch)."""

from .engine import Engine, EngineResult

__all__ = ["Engine", "EngineResult"]
