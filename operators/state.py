"""Tracked results kept in memory for the session, keyed by the tracked file's path and the estimator.

The Track operator saves them in Blender's user cache folder (``default_tracks_dir()``) or the folder
the user picks (Source › Tracks Cache), never next to the .blend. ``forget_all()`` runs on unregister.

Tracks are large (478 landmarks per frame), so the scene stores only a summary
(``scene.mimic.tracked``) and the path of the TRACKS.json (or Live Link CSV) they were saved to;
the ``Tracks`` object lives in this module's cache. After reopening a .blend the cache is empty
and ``current_tracks`` reloads the saved file.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import bpy

from ..addon.io import tracks as tracks_mod
from ..addon.errors import InputError
from ..addon.io.tracks import Track, Tracks

_CACHE: dict[tuple[str, str], Tracks] = {}     # (source path key, estimator) -> tracks


def key_for(path) -> str:
    """The cache key of a source path: absolute (Blender's ``//`` resolved), normalised."""
    if not path:
        return ""
    return os.path.normpath(bpy.path.abspath(str(path)))


def default_tracks_dir() -> Path:
    """Blender's user cache folder for Mimic's tracks (``character_analysis.default_cache_dir()``/tracks),
    the temp folder if Blender offers none. Never the .blend's folder: it may be read-only or shared."""
    try:
        from .character_analysis import default_cache_dir
        return default_cache_dir() / "tracks"
    except Exception:                       # no user resource folder (odd set-ups): the temp folder
        return Path(tempfile.gettempdir()) / "mimic" / "tracks"


def tracks_file_for(source: str, estimator: str = "", folder: str | os.PathLike | None = None) -> Path:
    """Where the TRACKS.json of ``source`` tracked with ``estimator`` goes: ``folder`` (the sidebar's
    Tracks Cache folder) or ``default_tracks_dir()``. The name holds the source path's and the
    estimator's digest, so clips of one name and takes of one clip by two estimators never collide."""
    stem = Path(source).stem or "clip"
    text = f"{key_for(source)}\0{estimator or ''}"
    digest = hashlib.sha1(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    root = Path(bpy.path.abspath(str(folder))) if folder else default_tracks_dir()
    return root / f"{stem}-{estimator or 'default'}-{digest}.tracks.json"


def cache_key(source_key: str, estimator: str | None) -> tuple[str, str]:
    """The in-memory cache's key: the source and the estimator that tracked it."""
    return (source_key, estimator or "")


def remember(scene, tracks: Tracks, saved_path: str | os.PathLike | None = None, key: str | None = None) -> str:
    """Cache ``tracks`` and make them the scene's current tracks (summary in ``scene.mimic.tracked``)."""
    key = key or key_for(tracks.source)
    _CACHE[cache_key(key, tracks.estimator)] = tracks
    s = scene.mimic
    t = s.tracked
    t.source = key
    t.kind = tracks.kind
    t.frames = tracks.frame_count
    t.declared_frames = int(getattr(tracks, "declared_frame_count", None) or 0)
    t.start_timecode = getattr(tracks, "start_timecode", "") or ""
    t.faces = len(tracks.tracks)
    t.track_ids = ", ".join(str(tr.id) for tr in tracks.tracks)
    t.people = people_summary(tracks)
    t.people_ids.clear()
    if tracks.people:
        from ..addon.tracking.casting import ranked
        for p in ranked(tracks):
            t.people_ids.add().name = p.id
    forget_thumbnails()
    t.fps = float(tracks.fps)
    t.estimator = tracks.estimator or ""
    t.path = str(saved_path) if saved_path else ""
    last = max(tracks.frame_count - 1, 0)
    if not s.use_range:
        s.range_start, s.range_end = 0, last
    else:
        s.range_end = min(s.range_end, last)
        s.range_start = min(s.range_start, s.range_end)
    return key


def forget_all() -> None:
    _CACHE.clear()
    forget_thumbnails()


# -- the people's faces in the sidebar --------------------------------------------------------------------------
_THUMBS: dict = {"previews": None, "source": ""}    # a bpy.utils.previews collection: one icon per person id


def forget_thumbnails() -> None:
    """Drop the people's thumbnails (new tracks, unregister)."""
    if _THUMBS["previews"] is not None:
        import bpy.utils.previews
        bpy.utils.previews.remove(_THUMBS["previews"])
    _THUMBS.update(previews=None, source="")


def load_thumbnails(scene) -> int:
    """Cut every person's thumbnail from the tracked clip (``casting.thumbnail_images``) into icons the
    sidebar shows beside their lines; returns how many. InputError when the clip cannot be read."""
    import bpy.utils.previews
    import numpy as np
    from ..addon.tracking import casting
    tracks = current_tracks(scene)
    if not tracks.people:
        raise InputError("these tracks have no people (a Live Link CSV, or tracked with people off)")
    images = casting.thumbnail_images(tracks, casting.ranked(tracks))
    forget_thumbnails()
    previews = bpy.utils.previews.new()
    for pid, bgr in images.items():
        h, w = bgr.shape[:2]
        rgba = np.ones((h, w, 4), np.float32)
        rgba[..., :3] = bgr[::-1, :, ::-1] / 255.0            # Blender's pixels: bottom row first, RGB(A)
        icon = previews.new(pid)
        icon.image_size = (w, h)
        icon.image_pixels_float.foreach_set(rgba.ravel())
    _THUMBS.update(previews=previews, source=scene.mimic.tracked.source)
    return len(images)


def thumbnail(scene, person_id: str):
    """A person's thumbnail (an ``ImagePreview``), None when none is loaded for the scene's current tracks."""
    previews = _THUMBS["previews"]
    if previews is None or _THUMBS["source"] != scene.mimic.tracked.source or person_id not in previews:
        return None
    return previews[person_id]


def thumbnail_icon(scene, person_id: str) -> int:
    """The icon id of a person's thumbnail (0: none loaded, or background mode, where Blender makes no icons)."""
    preview = thumbnail(scene, person_id)
    return preview.icon_id if preview is not None else 0


def cached(key: str, estimator: str | None = "") -> Tracks | None:
    return _CACHE.get(cache_key(key, estimator))


def has_tracks(scene) -> bool:
    """Cheap (for polls): tracks are in memory or their saved file exists."""
    t = scene.mimic.tracked
    if not t.source:
        return False
    return cache_key(t.source, t.estimator) in _CACHE or (bool(t.path) and os.path.isfile(bpy.path.abspath(t.path)))


def current_tracks(scene) -> Tracks:
    """The scene's current tracks (from memory, else reloaded from the saved file)."""
    t = scene.mimic.tracked
    if not t.source:
        raise InputError("nothing tracked yet: track a video or import a Live Link CSV first")
    found = _CACHE.get(cache_key(t.source, t.estimator))
    if found is not None:
        return found
    path = bpy.path.abspath(t.path) if t.path else ""
    if not path or not os.path.isfile(path):
        raise InputError(f"the tracks of '{Path(t.source).name}' are no longer available "
                         f"({path or 'never saved'}): track the clip again")
    if path.lower().endswith(".csv"):
        from ..addon.io import livelink
        found = livelink.read_tracks(path)
    else:
        found = tracks_mod.load(path)
    _CACHE[cache_key(t.source, t.estimator)] = found
    return found


def track_for(tracks: Tracks, track_id: int | str) -> Track:
    """The track a target follows: a person id (``"P2"``: all their tracks), a track id, or < 0: the main
    person's (all their tracks; the longest track when the tracks have no people table)."""
    if not tracks.tracks:
        raise InputError(f"no face was found in '{Path(tracks.source).name}'")
    return tracks.face_track(face_arg(track_id))


def face_arg(face: int | str) -> int | str | None:
    """``face_of``'s value as ``Tracks.face_track`` / ``core.retarget`` take it (None: the main person)."""
    if isinstance(face, str):
        from ..addon.io.tracks import face_key
        return face_key(face)
    return None if face < 0 else face


def people_summary(tracks: Tracks) -> str:
    """The sidebar's people lines (main first): ``P1: 149 frames, tracks 0, 6, 7``; empty without people."""
    if not tracks.people:
        return ""
    from ..addon.tracking.casting import ranked
    return "\n".join(f"{p.id}: {p.frames} frames, track{'s' if len(p.tracks) > 1 else ''} "
                     f"{', '.join(map(str, p.tracks))}" for p in ranked(tracks))
