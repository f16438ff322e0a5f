"""CycleGAN position maps (seed thesis ch. 7, issue 10): human face image → the character's whole mesh.

The character's mesh is written as a 2D UV **position map** (RGB = the surface's xyz at each texel,
relative to the neutral in a normalised head frame) so an image-to-image network can produce it.
``posmap`` is the bpy-free codec (layout, rasterizer, encode / decode, round-trip error); the bpy
layer reads the mesh arrays in ``operators/posmap_io.py``. ``crops`` cuts the aligned human face crops
(domain A) and measures the human's signals, ``model`` opens a trained model folder (onnxruntime) and
projects meshes onto the controls, ``method`` registers the ``cyclegan`` retarget method, ``render`` draws
meshes for previews. Training is offline: ``training/cyclegan/``.
"""
from . import method  # noqa: F401  (registers the method)
