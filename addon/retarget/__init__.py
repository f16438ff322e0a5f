"""Stage 2, retargeting: the shared path every method plugs into (``core``: method registry,
per-method options, head/eye rotation, resampling to scene frames), the character description,
calibration, temporal filters and key reduction. Methods live in ``addon/methods/``. No bpy."""
