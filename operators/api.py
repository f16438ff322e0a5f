"""Mimic's Python API for pipeline scripts (used by the operators and the CLI too).

    import mimic                      # or bl_ext.<repo>.mimic inside Blender
    tracks = mimic.api.track("take.mp4")
    report = mimic.api.retarget(tracks, "ict_head", calibrate="auto")

``track`` and ``load_tracks`` are bpy-free; ``retarget`` reads and writes the current Blender file.
Errors are ``mimic.addon.errors.MimicError`` subclasses with messages written for users.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Callable, Iterable

from ..addon.io import livelink
from ..addon.io import tracks as tracks_mod
from ..addon.errors import InputError
from ..addon.methods.arkit.mapping import Mapping, load_preset
from ..addon.tracking.pipeline import track_video
from ..addon.retarget.filters import parse_strength
from ..addon.retarget.core import RetargetOptions, method_class, methods, retarget as core_retarget
from ..addon.io.tracks import Tracks

__all__ = ["track", "load_tracks", "people", "find_people", "merge_people", "split_person", "people_sheet",
           "save_tracks", "prepare", "build_method", "pose_library", "library_samples", "retarget", "retarget_many", "methods", "method_class", "add_audio", "takes", "use_take"]


def track(path: str | os.PathLike, *, estimator: str | None = None, fps: float | None = None,
          progress: Callable | None = None, people: bool = True) -> Tracks:
    """Track every face in a video, an image-sequence folder or an image (see ``addon.track_video``);
    ``people``: also group the tracks into people (``tracks.people``; ``people(tracks)`` lists them)."""
    return track_video(path, estimator=estimator, fps=fps, progress=progress, people=people)


def save_tracks(tracks: Tracks, path: str | os.PathLike) -> Path:
    """Write TRACKS.json and its landmarks (docs/tracks-format.md), e.g. after ``merge_people``."""
    return tracks_mod.save(tracks, path)


def people(tracks: Tracks) -> list:
    """The people of ``tracks`` (``addon.io.tracks.Person``: ``id`` "P1", ``tracks``, ``frames``, ``samples``,
    ``thumbnail``), the main person (the most frames) first. ``InputError`` when the tracks have no people
    table (a version-1 file, a Live Link CSV, ``track(..., people=False)``): ``find_people`` makes one."""
    from ..addon.tracking import casting
    return casting.ranked(tracks)


def find_people(tracks: Tracks, video: str | os.PathLike | None = None, *, threshold: float | None = None) -> list:
    """Group the tracks into people again from their clip (``video``, default ``tracks.source``), replacing
    ``tracks.people`` (merges and splits included); returns ``people(tracks)``."""
    from ..addon.io.video import open_source
    from ..addon.tracking import casting, people as people_mod
    source = open_source(video if video is not None else tracks.source)
    casting.find_people(tracks, source, threshold=people_mod.DEFAULT_THRESHOLD if threshold is None else threshold)
    return people(tracks)


def merge_people(tracks: Tracks, *person_ids: str):
    """Make these people one person, under the first id given (``merge_people(tracks, "P1", "P3")``);
    ``InputError`` when two of their tracks share a frame. Returns the person; ``save_tracks`` keeps it."""
    from ..addon.tracking import casting
    return casting.merge(tracks, person_ids)


def split_person(tracks: Tracks, person_id: str, track_ids: Iterable[int]):
    """Take tracks ``track_ids`` out of person ``person_id`` into a new person (the next free id); returns it."""
    from ..addon.tracking import casting
    return casting.split(tracks, person_id, list(track_ids))


def people_sheet(tracks: Tracks, path: str | os.PathLike) -> Path:
    """Write the people's contact sheet PNG (a thumbnail per person with its id, frames and shots), atomically."""
    from ..addon.tracking import casting
    return casting.write_contact_sheet(tracks, path)


def load_tracks(path: str | os.PathLike, fps: float | None = None) -> Tracks:
    """Read a TRACKS.json written by ``cli.py track`` or a Live Link Face CSV."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        return livelink.read_tracks(p, fps=fps)
    return tracks_mod.load(p)


def _object(target):
    from .scene_data import get_object
    return get_object(target) if isinstance(target, str) else target


def prepare(target, mapping: Mapping | str | os.PathLike | None = None, head_bone: str | None = None,
            head_object: str | None = None, method: str = "arkit", method_options: dict | None = None,
            **state):
    """Describe ``target`` and build the retargeting method for it (for ``arkit``: resolve the
    mapping, a preset path, a Mapping, or auto-match by name; for a learned method: its pose
    library and trained model, from the cache when valid).

    Raises ``InputError`` when the object is missing or the method cannot drive it, so callers can
    fail before tracking a long clip. Returns (object, Character, Method).
    """
    from .scene_data import describe

    obj = _object(target)
    character = describe(obj, head_bone=head_bone, head_object=head_object)
    if mapping is not None and not isinstance(mapping, Mapping):
        mapping = load_preset(mapping, character)
    return obj, character, build_method(obj, character, method, method_options, mapping=mapping, **state)


def set_bone_ranges(target, ranges: Iterable[str]) -> list[str]:
    """Declare pose-bone channels the learned methods ``exprgen`` and ``cmlp`` may drive on
    mesh ``target``, each with its range: ``'Rig:pose.bones["jaw"].rotation_euler[0]=-0.4:0.1'``
    (``docs/exprgen.md``, "Bone rigs"; radians for rotations, the bone's own axes for locations). A rig
    often has no limits set, so no channel is sampled without a declared range. The armature must
    deform ``target`` (an Armature modifier). Kept on the object (custom property
    ``mimic_bone_ranges``, saved with the .blend); checked first, nothing is written on bad input;
    an empty list removes them. Returns the stored declarations."""
    from .scene_data import set_bone_ranges as store
    from ..addon.retarget.character import format_bone_range
    return [format_bone_range(c) for c in store(_object(target), list(ranges))]


def bone_ranges(target) -> list[str]:
    """The bone ranges declared on mesh ``target`` (``set_bone_ranges``)."""
    from .scene_data import stored_bone_ranges
    return stored_bone_ranges(_object(target))


def build_method(obj, character, method: str = "arkit", method_options: dict | None = None, *,
                 mapping: Mapping | None = None, primary=None, cache_dir=None, landmarks: dict | None = None,
                 progress: Callable | None = None, library_mixtures: int | None = None):
    """The method ``method`` built for ``character`` (the description of ``obj``).

    A learned method (``needs_library``) gets the character's pose library first, from the cache
    when valid (``cache_dir``, default Blender's user cache folder), otherwise built with progress;
    ``landmarks``: {object name: landmark file} overrides the landmarks stored on the object (custom
    property ``mimic_landmarks``, set in the sidebar), which override the automatic ones."""
    cls = method_class(method)
    settings = cls.settings(method_options)
    state: dict = {"mapping": mapping, "obj": obj, "primary": primary, "progress": progress}
    if getattr(cls, "needs_library", False):
        from .character_analysis import default_cache_dir
        cache = Path(cache_dir) if cache_dir else default_cache_dir()
        state["library"] = pose_library(obj, character, method=method, method_options=method_options,
                                        cache_dir=cache, landmarks=(landmarks or {}).get(obj.name),
                                        samples=library_mixtures, progress=progress)[0]
        state["cache_dir"] = cache
    return cls.build(character, settings, **state)


def library_samples(method: str = "exprgen", method_options: dict | None = None) -> int:
    """Random mixtures in the pose library a learned method builds on (its ``samples`` option, else
    ExprGen's: a C-MLP secondary's library is sampled as a primary's)."""
    settings = method_class(method).settings(method_options)
    return int(settings.get("samples", method_class("exprgen").settings({})["samples"]))


def pose_library(obj, character=None, *, method: str = "exprgen", method_options: dict | None = None,
                 cache_dir=None, landmarks=None, samples: int | None = None, renders: int = 0,
                 progress: Callable | None = None, cancel: Callable[[], bool] | None = None, steps: bool = False):
    """The pose library of mesh ``obj`` (``character``: its description, default ``describe(obj)``)
    as a learned method builds it: from the cache when valid, else built (and saved atomically).

    ``landmarks``: {name: vertex} or a landmark file; None uses the landmarks stored on the object
    (custom property ``mimic_landmarks``, set in the sidebar) and, without them, finds them on a
    front render. ``samples``: random mixtures (default ``library_samples(method, method_options)``);
    ``renders``: thumbnails. Returns (PoseLibrary, its cache path); with ``steps`` a generator
    instead (``character_analysis.library_steps``: yields per pose, returns the library) and the path.
    """
    from .character_analysis import default_cache_dir, drain, library_path, library_steps
    from .landmarks import stored_vertices
    from .scene_data import describe

    obj = _object(obj)
    if obj.type != "MESH":
        raise InputError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh: a pose library samples a mesh's "
                         f"shape keys and custom properties")
    character = character if character is not None else describe(obj)
    cache = Path(cache_dir) if cache_dir else default_cache_dir()
    if landmarks is None:
        landmarks = stored_vertices(obj)
    n = int(samples) if samples is not None else library_samples(method, method_options)
    path = library_path(obj, character, cache, landmarks, n_random=n)
    gen = library_steps(obj, character, cache, landmarks, n_random=n, renders=int(renders), progress=progress,
                        cancel=cancel)
    return (gen, path) if steps else (drain(gen), path)


def retarget(tracks: Tracks, target, *, mapping: Mapping | str | os.PathLike | None = None, method: str = "arkit",
             face: int | str | None = None, calibrate: str | int = "none", filter: str = "oneeuro",
             head_bone: str | None = None, head_object: str | None = None, frame_offset: float = 0.0, reduce: float | None = None,
             expressiveness: dict | None = None, clip_name: str | None = None, scene=None,
             cancel: Callable[[], bool] | None = None, method_options: dict | None = None,
             built=None, filter_strength: float | str | None = None, filter_params: dict | None = None,
             timecode_start: str | None = None, audio: bool = False, take: str | None = None,
             replace: bool = False, frame_range: tuple[int, int | None] | None = None, visibility: bool = True,
             blend_path: str | os.PathLike | None = None, **state) -> dict:
    """Bake one track onto one target object (a mesh with shape keys or an armature).

    ``method``: a name from ``methods()``; ``method_options``: that method's options by name
    (``method_class(method).options`` lists them; the same as the CLI flags and sidebar fields).
    ``mapping`` (arkit): a ``Mapping``, a preset JSON path, or None to auto-match by name.
    ``face``: a person id ("P1": all that person's tracks over the clip), a track id, or None: the main person
    (the one with the most frames; the longest track when the tracks have no people table). Report ``person``
    and ``tracks`` when a person drove it. ``calibrate`` (arkit): "none", "auto" or a
    0-based frame. ``filter``: "oneeuro", "kalman" or "none"; ``filter_strength``: a number (> 1 smooths
    more, 0 not at all) or per region ``"mouth=0.5,brows=2"`` (regions mouth, brows, eyes, blink, head);
    ``filter_params``: the filter's own parameters (``addon.retarget.filters``). ``timecode_start``: the
    timecode of the scene's start frame; a Live Link CSV's keys then go where their timecodes say
    (added to ``frame_offset``). ``head_bone`` / ``head_object``: what
    head rotation drives (default: a bone named like "Head" on an armature target; nothing on a
    mesh). ``built``: a method already built by ``prepare`` (not rebuilt). Keys go into a new
    Action, at the scene's frame rate starting at the scene's start frame plus ``frame_offset``; the
    bake is take ``take`` (default: the clip and the date and time) in the NLA of each animated
    datablock (one track per take, the newest solo and active: ``operators/takes.py``); ``replace``
    overwrites the take of that name (no name: the current take) instead of adding one (report
    ``take``: the name used). ``audio``: also put the source video's sound into the scene's sequencer as a
    strip starting where the clip's first frame is keyed (``add_audio``; the report's ``audio`` is the
    strip, or ``{"error": ...}`` when the source has no audio stream). ``frame_range``: ``(start, end)``
    0-based clip frames, both included (``end`` None: the last), as the sidebar's Range: only those
    frames are baked and ``start`` lands on the scene's start frame plus ``frame_offset`` (report
    ``range``). ``visibility``: an eye or mouth side the camera cannot see (head turned away) takes the
    visible side's values (``addon/tracking/visibility.py``; report ``visibility``: the frames inferred).
    A method that writes the whole mesh (``cyclegan`` with ``cyclegan_output="meshcache"``) also writes a
    PC2 file next to ``blend_path`` (the .blend the scene will be saved as; default the open file) and
    plays it with a Mesh Cache modifier whose path is relative to it (report ``mesh_cache``).
    Returns the report (channels keyed, frames keyed, unmatched channels, frames with no face).
    """
    import bpy
    from .bake import bake
    from .scene_data import scene_fps

    scene = scene or bpy.context.scene
    opts = dict(method_options or {})
    if method == "arkit":
        opts.setdefault("calibrate", calibrate)
        opts.setdefault("expressiveness", dict(expressiveness or {}))
    if built is None:
        _, _, built = prepare(target, mapping, head_bone, head_object, method=method, method_options=opts, **state)
    window = None
    if frame_range is not None:                 # as the sidebar's Range (bake_ops.BakeJob.from_scene)
        from ..addon.retarget import cliprange
        start, end = cliprange.resolve(tracks.frame_count, *frame_range)
        fps = scene_fps(scene)
        if timecode_start is not None:          # keys where their timecodes say; the range only trims
            frame_offset = frame_offset + timecode_offset(tracks, timecode_start, fps)
            shift = frame_offset + float(tracks.times[start]) * fps
        else:                                   # the range's first frame at the scene start + frame_offset
            shift = float(frame_offset)
            frame_offset = cliprange.retarget_offset(tracks.times, start, fps, frame_offset)
        window = cliprange.scene_window(tracks.times, start, end, fps, scene.frame_start, shift), (start, end)
    elif timecode_start is not None:
        frame_offset = frame_offset + timecode_offset(tracks, timecode_start, scene_fps(scene))
    fparams = dict(filter_params or {})
    if filter_strength is not None and filter != "none":
        fparams.update(parse_strength(filter_strength))
    options = RetargetOptions(method=method, filter=filter, filter_params=fparams, frame_offset=frame_offset,
                              start_frame=scene.frame_start, method_options=opts, visibility=visibility)
    curves = core_retarget(tracks, built, track_id=face, options=options, scene_fps=scene_fps(scene))
    if window is not None:
        from ..addon.retarget import cliprange
        curves = cliprange.trim_curves(curves, *window[0], window[1])
    clip = clip_name or Path(tracks.source).stem or "mimic"
    record = bake(curves, clip, reduce=reduce, cancel=cancel, take=take, replace=replace)
    report = dict(curves.report)
    report["actions"] = [a.name for a in record.actions]
    report["keys"] = record.keys
    report["cancelled"] = record.cancelled
    report["take"] = None if record.cancelled else next(iter(record.takes.names.values()), None)
    if curves.mesh_cache is not None and not record.cancelled:
        from . import meshcache
        report["mesh_cache"] = meshcache.apply(_object(target), *curves.mesh_cache, blend=blend_path,
                                               take=report["take"])
    if audio and not record.cancelled:
        try:
            report["audio"] = add_audio(tracks.source, scene=scene, frame_start=scene.frame_start + frame_offset)
        except InputError as exc:
            report["audio"] = {"error": str(exc)}
    return report


def add_audio(video: str | os.PathLike, scene=None, frame_start: float | None = None) -> dict:
    """Add ``video``'s audio to ``scene`` (default: the current one) as a sound strip starting at
    scene frame ``frame_start`` (default: the scene's start frame, where a bake with no frame offset
    puts the clip's first frame). Re-adding the same file moves its strip. Returns ``{"strip",
    "frame_start", "channel", "samplerate", "channels", "replaced"}``; raises ``InputError`` (a
    ``NoAudioError``: "... has no audio stream") when there is no sound to add."""
    from .audio import add_audio as _add
    return _add(video, scene, frame_start)


def _animated(target) -> list:
    obj = _object(target)
    key = getattr(obj.data, "shape_keys", None) if obj.type == "MESH" else None
    return [d for d in (obj, key) if d is not None]


def takes(target) -> list[str]:
    """The take names baked onto ``target`` (its object and shape keys), oldest first."""
    from . import takes as takes_mod
    return list(dict.fromkeys(n for d in _animated(target) for n in takes_mod.names(d)))


def use_take(target, name: str) -> None:
    """Make take ``name`` the active one on ``target`` (its NLA track solo, its action active)."""
    from . import takes as takes_mod
    if not [d for d in _animated(target) if takes_mod.use(d, name)]:
        raise InputError(f"'{_object(target).name}' has no take '{name}' (takes: {', '.join(takes(target)) or 'none'})")


def timecode_offset(tracks: Tracks, timecode_start: str, fps: float) -> float:
    """Scene frames to add so each key lands where its timecode says, the scene's start frame being
    ``timecode_start`` (``HH:MM:SS:FF`` at ``fps``, or drop-frame ``HH:MM:SS;FF``)."""
    start = getattr(tracks, "start_time", None)
    if start is None:
        raise InputError(f"{tracks.source} has no start timecode (only Live Link Face CSVs have one); "
                         f"align it with frame_offset instead")
    scene_start = livelink.timecode_seconds(timecode_start, fps)
    delta = start - scene_start
    if abs(delta) > 43200.0:       # across midnight (a take at 00:00:00 after a start at 23:59:59): the nearer day
        delta -= 86400.0 if delta > 0 else -86400.0
    return round(delta * fps, 6)


def retarget_many(tracks: Tracks, pairs: Iterable[tuple[int | str | None, object]], **options) -> list[dict]:
    """Several (face, target) pairs from one clip (a face: a person id "P1", a track id or None, the main
    person), e.g. ``[("P1", "koala"), ("P2", "lapin")]``: several faces onto several characters,
    all one take. A target that cannot be baked (``InputError``: nothing to map, no such object or
    track) is skipped with a warning: its entry is ``{"target", "track", "skipped": reason}``;
    ``InputError`` only when nothing at all could be baked."""
    pairs = list(pairs)
    names = [getattr(t, "name", t) for _, t in pairs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:          # the second bake would silently replace the first
        raise InputError(f"{', '.join(map(str, twice))} given twice: one track per object")
    if not pairs:
        raise InputError("no targets given")
    if options.get("take") is None and not options.get("replace"):     # one take name for the whole bake
        from .takes import default_name
        options["take"] = default_name(options.get("clip_name") or Path(tracks.source).stem or "mimic")
    reports, skipped = [], []
    for face, target in pairs:
        try:
            reports.append(retarget(tracks, target, face=face, **options))
        except InputError as exc:       # one unusable target does not block the others
            if len(pairs) == 1:
                raise
            name = str(getattr(target, "name", target))
            skipped.append(f"{name}: {exc}")
            warnings.warn(f"skipped {name}: {exc}", stacklevel=2)
            reports.append({"target": name, "track": face, "skipped": str(exc)})
    if len(skipped) == len(pairs):
        raise InputError("nothing could be baked: " + "; ".join(skipped))
    return reports
