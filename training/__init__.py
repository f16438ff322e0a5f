"""Development-only code: fetching, converting and training models (needs torch/onnx; never shipped)."""
