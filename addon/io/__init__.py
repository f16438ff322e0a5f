"""Input and output of the core: streaming video / image-sequence sources, tracks files (JSON +
landmarks npz), Live Link Face CSV, and preview images of tracked frames. No bpy."""
