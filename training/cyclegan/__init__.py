"""Offline training of the ``cyclegan`` retarget method (issue 10): ``nets`` (generators, PatchGANs,
the vertex critic) and ``train`` (the loop, checkpoints, previews, ONNX export and model card).
torch CPU; never shipped in the extension, started as a subprocess by ``cli.py character train-cyclegan``."""
