"""Exporters: a trained actor to the forms it deploys as, the fixed-point netlist (quantized by
lisan_deploy/fixedpoint/quantize.py, built by lisan_deploy/netlist.py), its integer ONNX model
(onnx_int.py), the float actor as float ONNX (onnx_float.py: a DAN actor's only form) and as NIR
(nir_export.py; nir_policy.py runs it in Norse or snnTorch), and dependency-free C99 from the netlist
(runtime/c_codegen.py); `lisan-export` writes them and `lisan-verify` replays a run's log through the
actor. The Python API (docs/python-api.md), gathered here from the packages that define it:"""

from lisan_deploy.lazy import lazy_api

_API = {"spec_from_actor": "lisan_deploy.training.actor_spec",
        "mlp_spec_from_actor": "lisan_deploy.training.actor_spec",
        "build_netlist": "lisan_deploy.netlist", "build_float_onnx": ".onnx_float", "build_integer_onnx": ".onnx_int",
        "quantize_actor": "lisan_deploy.fixedpoint.quantize"}
__all__ = list(_API)
__getattr__, __dir__ = lazy_api(__name__, _API)  # onnx loads on first use, not with lisan-export's parser
