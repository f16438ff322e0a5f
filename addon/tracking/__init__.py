"""Stage 1, tracking: shot cuts → face detection → track association → 478 landmarks → head pose
and gaze → coefficient estimators (``estimators/``), run by ``pipeline.track_video``. No bpy."""
