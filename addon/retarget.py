"""Retargeting: tracked faces → per-frame values of a character's controls, at scene frames.

One path serves every method: a retargeter (registered by name) turns one track into target
values at the track's own frame times; the shared tail resamples them to the scene's frame rate
and reports what was keyed. The "arkit" method (blendshape retargeting, seed thesis ch. 3):
neutral calibration → per-region expressiveness → temporal filter (per source channel) →
mapping table (gain, offset, clamp, invert; several sources per target and several targets per
source) → head / eye rotations composed for the rig's own bone axes. Example-based methods
(ExprGen, C-MLP, CycleGAN position maps) register here with the same signature.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import calibration, filters, naming, posemath
from .arkit import ARKIT_52
from .character import BONE, OBJECT, Character, Control
from .errors import InputError, NoFaceError
from .mapping import Mapping
from .resample import to_scene_frames
from .tracks import Track, Tracks

from .naming import POSE_AXIS, POSE_SOURCES

_SLOT = {axis: angle for angle, axis in POSE_AXIS.items()}   # rotation_euler slot -> tracked angle


@dataclass
class RetargetOptions:
    method: str = "arkit"
    calibrate: str | int = "none"          # "none" | "auto" | a 0-based frame index of the track's clip
    filter: str = "oneeuro"                # filters.FILTERS
    filter_params: dict = field(default_factory=dict)
    expressiveness: dict = field(default_factory=dict)   # region -> factor (brows, eyes, mouth, jaw)
    frame_offset: float = 0.0              # scene frames added to every key
    start_frame: int = 1                   # scene frame of the clip's first frame (before the offset)


@dataclass
class TargetCurves:
    """What to key on one character: values[i, j] for controls[j] at scene frame frames[i] (NaN: no key)."""
    character: str
    frames: np.ndarray
    controls: list[Control]
    values: np.ndarray
    report: dict


def source_values(tracks: Tracks, track: Track) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per-frame source channels of one track over the whole clip (NaN where the face is absent)."""
    dense = tracks.dense(track)
    values = {name: dense["coefficients"][:, i].astype(np.float64) for i, name in enumerate(ARKIT_52)}
    rot, gaze = dense["rotation"].astype(np.float64), dense["gaze"].astype(np.float64)
    values.update(headYaw=rot[:, 0], headPitch=rot[:, 1], headRoll=rot[:, 2],
                  rightEyeYaw=gaze[:, 0, 0], rightEyePitch=gaze[:, 0, 1],
                  leftEyeYaw=gaze[:, 1, 0], leftEyePitch=gaze[:, 1, 1])
    return values, dense["present"]


class Retargeter:
    name = "base"

    def solve(self, tracks: Tracks, track: Track, character: Character, mapping: Mapping,
              options: RetargetOptions) -> tuple[list[Control], np.ndarray, dict]:
        """Target controls and (frame_count, C) values at the clip's frame times, plus report entries."""
        raise NotImplementedError


_REGISTRY: dict[str, Callable[[], Retargeter]] = {}


def register(name: str):
    def deco(cls):
        _REGISTRY[name] = cls
        return cls
    return deco


def methods() -> list[str]:
    return sorted(_REGISTRY)


@register("arkit")
class ArkitRetargeter(Retargeter):
    """Blendshape retargeting through a mapping table."""
    name = "arkit"

    def solve(self, tracks, track, character, mapping, options):
        values, present = source_values(tracks, track)
        coeffs = np.stack([values[n] for n in ARKIT_52], axis=1)
        report: dict = {}
        if options.calibrate not in ("none", None):
            frame = (calibration.auto_neutral_frame(coeffs, present) if options.calibrate == "auto"
                     else int(options.calibrate))
            if not 0 <= frame < len(coeffs) or not present[frame]:
                raise InputError(f"calibration frame {frame} has no tracked face (track {track.id})")
            coeffs = calibration.subtract_neutral(coeffs, coeffs[frame])
            report["neutral_frame"] = frame
        if options.expressiveness:
            coeffs = calibration.apply_expressiveness(coeffs, options.expressiveness)
        names = list(ARKIT_52) + list(POSE_SOURCES)
        stacked = np.concatenate([coeffs, np.stack([values[n] for n in POSE_SOURCES], axis=1)], axis=1)
        used = [i for i, n in enumerate(names) if n in set(mapping.sources())]
        smoothed = stacked.copy()
        if used:
            smoothed[:, used] = filters.smooth(stacked[:, used], tracks.times, [names[i] for i in used],
                                               method=options.filter, **options.filter_params)
        mapped = mapping.evaluate({n: smoothed[:, i] for i, n in enumerate(names)})
        controls, columns = [], []
        rotations: dict[str, dict[str, np.ndarray]] = {}
        for key, col in mapped.items():
            control = character.find(key)
            if control is None:
                continue
            if (control.kind in (BONE, OBJECT) and control.channel.startswith("rotation_euler")
                    and control.name in character.bone_rest):
                slot = _SLOT[int(control.channel[-2])]
                rotations.setdefault((control.kind, control.object, control.name), {})[slot] = col
                continue
            controls.append(control)
            columns.append(col)
        for (kind, obj, name), parts in rotations.items():
            zero = np.zeros(len(coeffs))
            yaw, pitch, roll = (parts.get(k, zero) for k in ("yaw", "pitch", "roll"))
            finite = [np.nan_to_num(a) for a in (yaw, pitch, roll)]
            rest = character.bone_rest[name]
            if kind == BONE:     # a bone: the turn expressed in its own rest axes
                r = posemath.local_rotations(*finite, rest)
            else:                # an object: the turn applied on top of its current rotation
                r = posemath.local_rotations(*finite) @ np.asarray(rest, float)
            path, vals = posemath.rotation_channels(r, character.rotation_modes.get(name, "QUATERNION"))
            absent = ~np.isfinite(yaw) | ~np.isfinite(pitch) | ~np.isfinite(roll)
            vals[absent] = np.nan
            for i in range(vals.shape[1]):
                controls.append(Control(kind, obj, name, channel=f"{path}[{i}]", minimum=-np.inf, maximum=np.inf))
                columns.append(vals[:, i])
        values_out = np.stack(columns, axis=1) if columns else np.zeros((len(coeffs), 0))
        return controls, values_out, report


def create_mapping(character: Character, mapping: Mapping | None) -> Mapping:
    m = mapping if mapping is not None else naming.auto_match(character)
    if not m.targets():
        raise InputError(f"no mappable channels on '{character.name}': none of its controls matches a tracked "
                         f"channel (unmatched: {', '.join(m.unmatched_targets[:8]) or 'none'})")
    return m


def retarget(tracks: Tracks, character: Character, *, track_id: int | None = None, mapping: Mapping | None = None,
             options: RetargetOptions | None = None, scene_fps: float | None = None) -> TargetCurves:
    """Values to key on ``character`` from one track (``track_id``, default the main track)."""
    options = options or RetargetOptions()
    if options.method not in _REGISTRY:
        raise InputError(f"unknown retargeting method '{options.method}' (available: {', '.join(methods())})")
    if not tracks.tracks:
        raise NoFaceError(f"no face found in the whole clip ({tracks.source})")
    track = tracks.track(track_id) if track_id is not None else tracks.main_track()
    mapping = create_mapping(character, mapping)
    controls, values, extra = _REGISTRY[options.method]().solve(tracks, track, character, mapping, options)
    fps = scene_fps or tracks.fps
    frames, scene_values = to_scene_frames(tracks.times, values, fps, options.frame_offset, options.start_frame)
    keyed = [c.key for j, c in enumerate(controls) if np.isfinite(scene_values[:, j]).any()]
    present = np.zeros(tracks.frame_count, bool)
    present[track.frames] = True
    report = {
        "target": character.name, "method": options.method, "track": track.id,
        "channels_keyed": keyed,
        "frames_keyed": int(np.isfinite(scene_values).any(axis=1).sum()) if len(controls) else 0,
        "unmatched_channels": list(mapping.unmatched_sources),
        "unmatched_controls": list(mapping.unmatched_targets),
        "frames_without_face": np.flatnonzero(~present).tolist(),
        "mapping": [{"source": r.source, "target": r.target} for r in mapping.rows if r.enabled],
        **extra,
    }
    return TargetCurves(character.name, frames, controls, scene_values.astype(np.float32), report)
