"""Streaming WinT3R 3D reconstruction from Python: numpy frames in, poses and point maps out.

>>> import wint3r
>>> model = wint3r.Model("onnx/tiny")
>>> stream = model.stream()
>>> for path in paths:
...     for frame in stream.push(path):
...         print(frame.index, frame.pose[:3, 3])
>>> rest = stream.finish()

The ONNX Runtime library is the installed ``onnxruntime`` package's
``capi/libonnxruntime.so.1.31.1`` unless ``ort_lib=`` names another one.
"""

from wint3r._wint3r import (
    Error,
    Frame,
    InputError,
    InternalError,
    IoError,
    Model,
    ModelError,
    NonFiniteError,
    OrtError,
    Stream,
    __version__,
    decode,
    eval,
    read_manifest,
    reconstruct,
)

__all__ = [
    "Error",
    "Frame",
    "InputError",
    "InternalError",
    "IoError",
    "Model",
    "ModelError",
    "NonFiniteError",
    "OrtError",
    "Stream",
    "__version__",
    "decode",
    "eval",
    "read_manifest",
    "reconstruct",
]
