"""CycleGAN position maps (seed thesis ch. 7, issue 10): human face image → the character's whole mesh.

The character's mesh is written as a 2D UV **position map** (RGB = the surface's xyz at each texel,
relative to the neutral in a normalised head frame) so an image-to-image network can produce it.
``posmap`` is the bpy-free codec (layout, rasterizer, encode / decode, round-trip error); the bpy
layer reads the mesh arrays in ``operators/posmap_io.py``. The GAN itself is not built yet.
"""
