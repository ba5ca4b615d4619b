"""The deployment runtime (no torch): a netlist run in closed loop by one of three backends that agree
bit for bit, the pure-numpy fixed-point engine (engine.py, wavefront.py), its integer ONNX model
(onnxruntime) and generated dependency-free C99 (c_codegen.py, compiled and called through ctypes by
c_backend.py); MCAP run logs (mcap_log.py, mcap_read.py, raster.py) and the commands lisan-run,
lisan-inspect and lisan-energy."""

from .engine import Engine, EngineResult

__all__ = ["Engine", "EngineResult"]
