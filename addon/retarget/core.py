"""Retargeting: tracked faces → per-frame values of a character's controls, at scene frames.

One path serves every method::

    Source (one track's channels over the whole clip)
      → temporal filter of the channels the method reads (``Method.inputs``, shared)
      → ``Method.solve``: the character's expression controls at the clip's frame times
      → head / eye rotation onto the rig (``rotation.py``, shared after any method)
      → resampling to scene frames (``resample.py``) and the report.

A method is a class registered by name (``@register``). It is *built once per character* with
its per-character state (``Method.build``: the ``arkit`` method's mapping table, a learned
method's trained model and cache folder) and declares its options once (``Method.options``, a
tuple of ``Option``): the CLI flags (``cli.py``), the sidebar's properties and panel rows
(``operators/properties.py``, ``panels/sidebar.py``) and the API's keywords are all made from
that declaration, as Rigify's rig types do with ``add_parameters`` / ``parameters_ui``. The
methods themselves live in ``addon/methods/<name>/``.
"""
from __future__ import annotations

import math

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import filters, rotation
from ..channels import ARKIT_52
from ..errors import InputError, NoFaceError
from ..io.tracks import Track, Tracks
from ..tracking import visibility as visibility_mod
from .character import Character, Control
from .resample import to_scene_frames
from .rotation import POSE_SOURCES

OPTION_KINDS = ("float", "int", "bool", "enum", "str", "path")


@dataclass(frozen=True)
class Option:
    """One setting of a method, declared once.

    ``name`` is the API keyword and the sidebar property (``--name-with-dashes`` on the command
    line). ``kind``: one of ``OPTION_KINDS``; ``choices`` for "enum": ``(value, label, description)``.
    """
    name: str
    kind: str
    default: Any
    help: str
    label: str = ""
    choices: tuple = ()
    minimum: float | None = None
    maximum: float | None = None
    ui: bool = True          # shown in the sidebar (False: CLI / API only, e.g. a cache folder)

    def __post_init__(self):
        if self.kind not in OPTION_KINDS:
            raise ValueError(f"option {self.name}: kind {self.kind!r} not in {OPTION_KINDS}")

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def title(self) -> str:
        return self.label or self.name.replace("_", " ").title()

    def parse(self, value):
        """``value`` checked and converted (strings from the command line too); InputError if invalid."""
        if value is None:
            return self.default
        try:
            if self.kind == "float":
                v = float(value)
            elif self.kind == "int":
                v = int(value)
            elif self.kind == "bool":
                v = value if isinstance(value, bool) else str(value).lower() in ("1", "true", "yes", "on")
            else:
                v = str(value)
        except (TypeError, ValueError):
            raise InputError(f"{self.flag} expects a {self.kind}, got {value!r}") from None
        if self.kind == "enum" and v not in [c[0] for c in self.choices]:
            raise InputError(f"{self.flag} must be one of {', '.join(c[0] for c in self.choices)}, got {v!r}")
        if self.kind == "float" and not math.isfinite(v):          # NaN passes every range test
            raise InputError(f"{self.flag} expects a finite number, got {value!r}")
        if self.kind in ("float", "int"):
            if (self.minimum is not None and v < self.minimum) or (self.maximum is not None and v > self.maximum):
                raise InputError(f"{self.flag} must lie in [{self.minimum}, {self.maximum}], got {v}")
        return v


@dataclass
class RetargetOptions:
    """Settings of the shared path, plus the chosen method's own (``method_options``, by Option name)."""
    method: str = "arkit"
    filter: str = "oneeuro"                # filters.FILTERS
    filter_params: dict = field(default_factory=dict)
    frame_offset: float = 0.0              # scene frames added to every key
    start_frame: int = 1                   # scene frame of the clip's first frame (before the offset)
    method_options: dict = field(default_factory=dict)
    # the arkit method's settings, kept here for scripts written before methods had options of their own
    calibrate: str | int = "none"
    expressiveness: dict = field(default_factory=dict)
    # a hidden eye / mouth side takes the visible side's values (tracking/visibility.py; report "visibility")
    visibility: bool = True

    def settings(self, method: type["Method"]) -> dict:
        given = dict(self.method_options)
        legacy = {"calibrate": self.calibrate, "expressiveness": self.expressiveness}
        for name, value in legacy.items():
            if any(o.name == name for o in method.options) and name not in given:
                given[name] = value
        return method.settings(given)


@dataclass
class TargetCurves:
    """What to key on one character: values[i, j] for controls[j] at scene frame frames[i] (NaN: no key)."""
    character: str
    frames: np.ndarray
    controls: list[Control]
    values: np.ndarray
    report: dict
    # a method that writes the whole mesh (cyclegan's mesh-cache output): (frames (M,), (M, V, 3)
    # object-space vertex positions at scene frames; NaN rows: no face), else None
    mesh_cache: tuple | None = None


@dataclass
class Source:
    """One track's per-frame channels over the whole clip (NaN where the face is absent); a person's
    tracks come as one merged track (``Tracks.person_track``)."""
    tracks: Tracks
    track: Track
    channels: dict[str, np.ndarray]     # ARKIT_52 coefficients + POSE_SOURCES (radians)
    present: np.ndarray                 # (frames,) bool
    visibility: Any = None              # tracking.visibility.Visibility the channels were corrected with (None: off)

    @property
    def times(self) -> np.ndarray:
        return self.tracks.times

    @property
    def frame_count(self) -> int:
        return len(self.present)

    def coefficients(self) -> np.ndarray:
        return np.stack([self.channels[n] for n in ARKIT_52], axis=1)

    def landmarks(self) -> np.ndarray:
        """(frames, 478, 3) image-space landmarks of the track (NaN where absent)."""
        out = np.full((self.frame_count, *self.track.landmarks.shape[1:]), np.nan, np.float32)
        out[self.track.frames] = self.track.landmarks
        return out


def source_values(tracks: Tracks, track: Track) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per-frame source channels of one track over the whole clip (NaN where the face is absent)."""
    dense = tracks.dense(track)
    values = {name: dense["coefficients"][:, i].astype(np.float64) for i, name in enumerate(ARKIT_52)}
    rot, gaze = dense["rotation"].astype(np.float64), dense["gaze"].astype(np.float64)
    values.update(headYaw=rot[:, 0], headPitch=rot[:, 1], headRoll=rot[:, 2],
                  rightEyeYaw=gaze[:, 0, 0], rightEyePitch=gaze[:, 0, 1],
                  leftEyeYaw=gaze[:, 1, 0], leftEyePitch=gaze[:, 1, 1])
    return values, dense["present"]


@dataclass
class Solution:
    """A method's result at the clip's frame times.

    ``rotation``: per rotation control (a head / eye bone's or head object's ``rotation_euler[i]``)
    its column, when the method brings its own (the arkit mapping's pose rows); None: the shared
    default rows (``rotation.default_rows``) are used."""
    controls: list[Control]
    values: np.ndarray                  # (frames, len(controls))
    report: dict = field(default_factory=dict)
    rotation: dict | None = None
    filter_names: list[str] | None = None   # per column the name the filter reads its region from
    vertices: np.ndarray | None = None      # (frames, V, 3) the whole mesh per frame (cyclegan's mesh cache)


class Method:
    """A retargeting method built for one character. Subclasses set ``name``, ``label``,
    ``description``, ``options`` and implement ``build`` (classmethod) and ``solve``.

    ``needs_library``: the Blender layer must hand ``build`` the character's pose library
    (``library=``); ``filter_outputs``: the shared filter runs on the method's output controls
    (a learned method reads landmarks, not filterable channels) instead of only its inputs."""
    name = "base"
    label = "Base"
    description = ""
    options: tuple[Option, ...] = ()
    needs_library = False
    filter_outputs = False

    def __init__(self, character: Character, settings: dict):
        self.character = character
        self.settings_ = settings

    @classmethod
    def settings(cls, given: dict | None = None) -> dict:
        """Every option's value: ``given`` checked against the declaration, defaults for the rest."""
        given = dict(given or {})
        known = {o.name for o in cls.options}
        unknown = sorted(set(given) - known)
        if unknown:
            raise InputError(f"method '{cls.name}' has no option(s) {', '.join(unknown)} "
                             f"(options: {', '.join(sorted(known)) or 'none'})")
        return {o.name: o.parse(given.get(o.name)) for o in cls.options}

    @classmethod
    def build(cls, character: Character, settings: dict | None = None, **state) -> "Method":
        """The method with its per-character state; raises InputError when it cannot drive ``character``."""
        return cls(character, cls.settings(settings))

    def inputs(self) -> list[str]:
        """Source channels the method reads; the shared path filters them (and the pose) before ``solve``."""
        return []

    def preprocess(self, channels: dict[str, np.ndarray], present: np.ndarray) -> tuple[dict, dict]:
        """Before the filter: the channels changed (e.g. a neutral frame subtracted) and report entries."""
        return channels, {}

    def solve(self, source: Source) -> Solution:
        raise NotImplementedError


_REGISTRY: dict[str, type[Method]] = {}


def register(cls: type[Method]) -> type[Method]:
    """Class decorator: make a method available by its ``name``."""
    _REGISTRY[cls.name] = cls
    return cls


def _load() -> None:
    from .. import methods as methods_pkg
    methods_pkg.load_all()


def methods() -> list[str]:
    _load()
    return sorted(_REGISTRY, key=lambda n: (n != "arkit", n))


def method_class(name: str) -> type[Method]:
    _load()
    if name not in _REGISTRY:
        raise InputError(f"unknown retargeting method '{name}' (available: {', '.join(methods())})")
    return _REGISTRY[name]


def all_options() -> list[tuple[str, Option]]:
    """Every registered method's options as (method name, Option), in registry order."""
    return [(m, o) for m in methods() for o in _REGISTRY[m].options]


def build(character: Character, options: RetargetOptions | None = None, **state) -> Method:
    """The chosen method built for ``character`` (``state``: e.g. ``mapping=``, ``cache_dir=``)."""
    options = options or RetargetOptions()
    cls = method_class(options.method)
    return cls.build(character, options.settings(cls), **state)


def shot_slices(tracks: Tracks, track: Track) -> list[slice] | None:
    """The clip's shots as slices when ``track`` (a person's, made of several tracks) is in more than one
    of them, else None: the filter then runs per shot, so no value is smoothed across a cut."""
    if not tracks.cuts or not len(track.frames):
        return None
    cuts = np.asarray(tracks.cuts)
    if np.searchsorted(cuts, track.frames[0], side="right") == np.searchsorted(cuts, track.frames[-1], side="right"):
        return None
    bounds = [0, *tracks.cuts, tracks.frame_count]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def _per_shot(fn, values: np.ndarray, times: np.ndarray, names, shots: list[slice] | None, **kw) -> np.ndarray:
    """``fn(values, times, names, **kw)`` on the whole clip, or shot by shot (``shot_slices``)."""
    if shots is None:
        return fn(values, times, names, **kw)
    out = np.full(np.shape(values), np.nan)
    for sl in shots:
        out[sl] = fn(values[sl], times[sl], names, **kw)
    return out


def solve_track(method: Method, tracks: Tracks, track: Track, options: RetargetOptions) -> Solution:
    """The shared path up to the clip-time values: filter → method → head / eye rotation."""
    channels, present = source_values(tracks, track)
    vis = visibility_mod.for_track(tracks, track) if options.visibility else None
    if vis is not None:                 # before everything else, so every method reads the corrected channels
        channels = visibility_mod.correct(channels, vis)
    channels, pre_report = method.preprocess(channels, present)
    read = [n for n in dict.fromkeys([*method.inputs(), *POSE_SOURCES]) if n in channels]
    if read and options.filter != "none":
        stacked = np.stack([channels[n] for n in read], axis=1)
        smoothed = _per_shot(filters.smooth, stacked, tracks.times, read, shot_slices(tracks, track),
                             method=options.filter, **options.filter_params)
        channels = dict(channels, **{n: smoothed[:, i] for i, n in enumerate(read)})
    elif options.filter_params:
        filters.smooth(np.zeros((0, 0)), np.zeros(0), [], method=options.filter, **options.filter_params)
    source = Source(tracks, track, channels, present, vis)
    sol = method.solve(source)
    if getattr(method, "filter_outputs", False) and options.filter != "none" and sol.values.shape[1]:
        smoothed = smooth_outputs(sol.values, tracks.times, sol.filter_names or [c.name for c in sol.controls],
                                  options, shot_slices(tracks, track))
        lo = np.array([min(c.minimum, c.maximum) for c in sol.controls], np.float64)
        hi = np.array([max(c.minimum, c.maximum) for c in sol.controls], np.float64)
        sol.values = np.clip(smoothed, lo, hi)          # a filter never takes a control out of its range
    columns = sol.rotation if sol.rotation is not None else rotation.default_columns(method.character, channels)
    rot_controls, rot_values = rotation.compose(method.character, columns, source.frame_count)
    controls = list(sol.controls) + rot_controls
    values = np.column_stack([sol.values, *rot_values]) if rot_values else sol.values
    report = {"visibility": vis.report() if vis is not None else None, **pre_report, **sol.report}
    return Solution(controls, values.reshape(source.frame_count, len(controls)), report, columns,
                    vertices=sol.vertices)


def smooth_outputs(values: np.ndarray, times: np.ndarray, names: list[str], options: RetargetOptions,
                   shots: list[slice] | None = None) -> np.ndarray:
    """The shared filter on a method's output controls, each column seen on its own range over the
    clip (5th-95th percentile), so that a control moving 0.2 of its slider is filtered as a tracked
    coefficient moving 0..1 is (the filters' speed terms and peak rule are set in those units)."""
    v = np.asarray(values, np.float64)
    with np.errstate(all="ignore"):
        lo, hi = np.nanpercentile(v, 5, axis=0), np.nanpercentile(v, 95, axis=0)
    span = np.where(np.isfinite(hi - lo) & (hi - lo > 1e-6), hi - lo, 1.0)
    base = np.where(np.isfinite(lo), lo, 0.0)
    out = _per_shot(filters.smooth, (v - base) / span, times, names, shots, method=options.filter,
                    **options.filter_params)
    return out * span + base


def retarget(tracks: Tracks, character: Character | Method, *, track_id: int | str | None = None,
             options: RetargetOptions | None = None, scene_fps: float | None = None, **state) -> TargetCurves:
    """Values to key on a character from one face: ``track_id`` a track id, a person id ("P1": all that
    person's tracks, one after the other), or None: the main person (the longest track when the tracks
    have no people table; ``Tracks.face_track``).

    ``character``: a ``Character`` (the method is built here, with ``state`` such as ``mapping=``)
    or a ``Method`` already built for it (a trained model is then not rebuilt per clip)."""
    options = options or RetargetOptions()
    method = character if isinstance(character, Method) else None
    if method is not None and method.name != options.method:
        raise InputError(f"method '{method.name}' was built, but the options ask for '{options.method}'")
    method_class(options.method)                               # an unknown name fails first
    if not tracks.tracks:
        raise NoFaceError(f"no face found in the whole clip ({tracks.source})")
    track = tracks.face_track(track_id)
    if method is None:
        method = build(character, options, **state)
    sol = solve_track(method, tracks, track, options)
    fps = scene_fps or tracks.fps
    frames, scene_values = to_scene_frames(tracks.times, sol.values, fps, options.frame_offset, options.start_frame)
    keyed = [c.key for j, c in enumerate(sol.controls) if np.isfinite(scene_values[:, j]).any()]
    present = np.zeros(tracks.frame_count, bool)
    present[track.frames] = True
    report = {
        "target": method.character.name, "method": options.method, "track": track.id,
        **({"person": track.person, "tracks": list(track.members)} if track.person else {}),
        "channels_keyed": keyed,
        "frames_keyed": int(np.isfinite(scene_values).any(axis=1).sum()) if len(sol.controls) else 0,
        "frames_without_face": np.flatnonzero(~present).tolist(),
        **sol.report,
    }
    mesh_cache = None
    if sol.vertices is not None:          # the whole mesh, resampled to scene frames as the keys are
        n = len(sol.vertices)
        _, verts = to_scene_frames(tracks.times, sol.vertices.reshape(n, -1), fps, options.frame_offset,
                                   options.start_frame)
        mesh_cache = (frames, verts.reshape(len(frames), -1, 3).astype(np.float32))
    return TargetCurves(method.character.name, frames, sol.controls, scene_values.astype(np.float32), report,
                        mesh_cache)

