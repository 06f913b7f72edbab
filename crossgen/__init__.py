"""crossgen: cross fields, SDF surfaces and field-aligned quad meshes.

The package is torch-free: the learned model runs through ONNX Runtime
(`crossgen.runtime`), training lives in the separate `training` package.
"""

__version__ = "0.1.0"
