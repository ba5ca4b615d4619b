"""Exporters: a trained float actor to a fixed-point netlist, integer ONNX and float ONNX.
The Python API (docs/python-api.md):"""

from .float_spec import spec_from_actor
from .netlist_export import build_netlist
from .onnx_float import build_float_onnx
from .onnx_int import build_integer_onnx
from .quantize import quantize_actor

__all__ = ["spec_from_actor", "build_netlist", "build_float_onnx", "build_integer_onnx", "quantize_actor"]
