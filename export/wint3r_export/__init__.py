"""WinT3R export pipeline: a checkpoint-compatible PyTorch model, four ONNX graphs and their contract."""

__version__ = "0.1.0"
