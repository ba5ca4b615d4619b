"""A small ONNX graph builder: named values, constants as initializers, one call per node."""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17


class GraphBuilder:
    def __init__(self, name: str):
        self.name = name
        self.nodes: list = []
        self.initializers: list = []
        self.inputs: list = []
        self.outputs: list = []
        self._count = 0
        self._consts: dict = {}

    def fresh(self, hint: str) -> str:
        self._count += 1
        return f"{hint}_{self._count}"

    def input(self, name: str, elem_type: int, shape: list) -> str:
        self.inputs.append(helper.make_tensor_value_info(name, elem_type, shape))
        return name

    def output(self, value: str, name: str, elem_type: int, shape: list) -> None:
        self.op("Identity", value, out=name)
        self.outputs.append(helper.make_tensor_value_info(name, elem_type, shape))

    def const(self, array, hint: str = "c") -> str:
        """An initializer; scalars and small arrays of equal value and dtype are shared."""
        array = np.asarray(array)
        key = None
        if array.size <= 4:
            key = (array.dtype.str, array.shape, array.tobytes())
            if key in self._consts:
                return self._consts[key]
        name = self.fresh(hint)
        self.initializers.append(numpy_helper.from_array(array, name))
        if key is not None:
            self._consts[key] = name
        return name

    def op(self, op_type: str, *inputs: str, out: str | None = None, **attrs) -> str:
        out = out or self.fresh(op_type.lower())
        self.nodes.append(helper.make_node(op_type, list(inputs), [out], **attrs))
        return out

    def stack(self, values: list[str]) -> str:
        """The values stacked along a new leading axis (Unsqueeze each at axis 0, then Concat)."""
        axis0 = self.const(np.array([0], np.int64))
        return self.op("Concat", *[self.op("Unsqueeze", v, axis0) for v in values], axis=0)

    def sum(self, values: list[str]) -> str:
        """The elementwise sum of the values, as a chain of Add nodes from the first (the first itself alone)."""
        total = values[0]
        for v in values[1:]:
            total = self.op("Add", total, v)
        return total

    def model(self, doc: str = "", metadata: dict | None = None) -> onnx.ModelProto:
        graph = helper.make_graph(self.nodes, self.name, self.inputs, self.outputs, self.initializers)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                  producer_name="lisan-deploy", doc_string=doc)
        model.ir_version = 8
        for k, v in (metadata or {}).items():
            model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=str(v)))
        onnx.checker.check_model(model, full_check=True)
        return model


INT32, FLOAT, UINT8 = TensorProto.INT32, TensorProto.FLOAT, TensorProto.UINT8
