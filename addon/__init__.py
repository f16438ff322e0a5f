"""Mimic's bpy-free core: video IO, face detection and tracking, estimators, track files.

The public API for scripts::

    from mimic.addon import track_video, load_tracks, save_tracks
    tracks = track_video("take.mp4")          # -> Tracks
    main = tracks.main_track()                # longest track
    save_tracks(tracks, "take.tracks.json")

Nothing in this package imports bpy.
"""
from .errors import InputError, MimicError, ModelError, NoFaceError, OutputError
from .tracking.pipeline import NoFaceWarning, RunStats, track_video
from .io.tracks import Track, Tracks
from .io.tracks import load as load_tracks
from .io.tracks import save as save_tracks

__all__ = ["track_video", "Tracks", "Track", "load_tracks", "save_tracks", "RunStats", "NoFaceWarning",
           "MimicError", "InputError", "OutputError", "NoFaceError", "ModelError"]
