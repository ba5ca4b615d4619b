"""Exporters: a trained float actor to a fixed-point netlist, integer ONNX and float ONNX.
The Python API (docs/python-api.md):"""

from lisan_deploy.lazy import lazy_api

_API = {"spec_from_actor": ".float_spec", "mlp_spec_from_actor": ".float_spec", "build_netlist": ".netlist_export", "build_float_onnx": ".onnx_float",
        "build_integer_onnx": ".onnx_int", "quantize_actor": ".quantize"}
__all__ = list(_API)
__getattr__, __dir__ = lazy_api(__name__, _API)  # onnx loads on first use, not with lisan-export's parser
