"""Exporters: a trained float actor to a fixed-point netlist, integer ONNX and float ONNX."""
