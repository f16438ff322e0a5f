"""Which side of the face the camera can see: per frame a visibility weight for each eye and each side
of the mouth, and the rule that keeps a hidden side from inventing an expression (numpy only).

With the head turned far enough, one eye goes behind the nose and one mouth corner behind the lips.
The landmark model still places them (it regresses a whole face) and the coefficient estimator still
reads them, but what it reads there is a guess: on short_hamilton_clip.mp4's turned-head shot (frames
211-274, yaw about -53 degrees) it reads ``eyeBlinkRight`` about 0.57 on the hidden right eye while the
visible left eye reads 0.24, so a character would wink through the whole shot.

**Weight** (``weights``): for each side, from the landmarks (x, y image pixels, z in the same scale) and
the head yaw:

- *geometry*: in the image, along the face's horizontal axis (outer eye corner to outer eye corner),
  how far the side's outer point (the outer eye corner; the mouth corner) lies beyond the nearest
  occluder (the nose ridge between the eyes, ``NOSE_RIDGE``; the lip midline, ``LIP_MIDLINE``), as a
  fraction of that eye's (half mouth's) own 3D width, which turning does not shorten. Frontal it is
  about 1.6 (eyes) and 0.8 (mouth); it reaches 0 when the outer point goes behind the occluder.
  ``GEOMETRY_RAMP`` maps it to [0, 1];
- *yaw*: the side turning away from the camera (the right side when yaw < 0, since yaw > 0 is the
  subject turning to their left) is always taken as visible below ``YAW_RAMP``'s first angle, and
  left to the geometry above its second.

The weight is the larger of the two (a side is hidden only when the head is turned *and* the
landmarks put the side behind the nose or lips), smoothed over time (a centred Gaussian of
``SMOOTH_FRAMES`` frames within each run of tracked frames, so it never pops). Measured on
short_hamilton_clip's tracks of 5 frames or more: the far eye's geometry fraction is at least 0.54
(track medians 1.1 to 1.6) on every track whose |yaw| stays within 42 degrees, and at most 0.15 (median
-0.07) on the turned-head track at 48 to 60 degrees (-0.22 at most on the 68 to 83 degree one); the far
mouth side's is at least 0.02 within 42 degrees and at most -0.03 on the turned-head track. A frame
without usable landmarks (a Live Link CSV has none, a synthetic track all zeros) counts as visible:
nothing is inferred without geometry.

**Rule** (``correct``): a side's channels become ``w² * own + (1 - w²) * substitute``, where the
substitute is the other side's value (weighted by *its* visibility) or else the side's own last value
while it was seen (``hold``); a side never seen in the run takes the two sides' mean. So a hidden eye
blinks with the visible one and a real wink, with both eyes visible (weight 1), is untouched. Eye
look channels are copied by direction, not by name: looking to the subject's left is ``eyeLookOutLeft``
on the left eye and ``eyeLookInRight`` on the right eye (ARKit), so ``eyeLookInRight`` takes
``eyeLookOutLeft`` and ``eyeLookOutRight`` takes ``eyeLookInLeft``; up / down and the gaze angles
(``rightEyeYaw`` ... , the same convention for both eyes) are copied as they are. A channel the source
does not produce (NaN) stays NaN. The weight counts squared because what the model reads on a half-hidden
eye (the weight near 0.5 while the head turns past 45 degrees) is nearly as unreliable as on a hidden one:
blending by ``w`` itself, hamilton's woman at yaw -45 to -48 degrees blinked 0.17 apart on those frames, by
``w²`` 0.066 (``cli.py bench-visibility`` measures it on every turned-head track).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SIDES = ("right", "left")                                   # the subject's, as in ARKit names
# (outer corner, inner corner) per eye, subject's right then left (MediaPipe face mesh)
EYE_CORNERS = ((33, 133), (263, 362))
MOUTH_CORNERS = (61, 291)
LIP_CENTRE = 0
NOSE_RIDGE = (168, 6, 197)          # the ridge at eye height: between the brows down to the lower lids
LIP_MIDLINE = (0, 13, 14, 17)       # upper lip, inner upper / lower, lower lip centres
NEEDED = EYE_CORNERS[0] + EYE_CORNERS[1] + MOUTH_CORNERS + NOSE_RIDGE + LIP_MIDLINE

# geometry fraction -> weight (smoothstep from the first value to the second)
GEOMETRY_RAMP = {"eye": (0.1, 0.4), "mouth": (-0.05, 0.15)}
# yaw of the side turning away (degrees): always visible below the first, geometry alone above the second
YAW_RAMP = {"eye": (35.0, 50.0), "mouth": (40.0, 55.0)}
SMOOTH_FRAMES = 1.5                 # Gaussian sigma, frames
INFERRED_BELOW = 0.5                # a side counts as inferred on a frame whose weight is below this
SEEN_FROM = 0.99                    # the weight from which a side's value is "seen" (and held later)

# (right-side channel, the left-side channel that means the same movement), per region
EYE_PAIRS = (
    ("eyeBlinkRight", "eyeBlinkLeft"), ("eyeSquintRight", "eyeSquintLeft"), ("eyeWideRight", "eyeWideLeft"),
    ("eyeLookUpRight", "eyeLookUpLeft"), ("eyeLookDownRight", "eyeLookDownLeft"),
    ("eyeLookInRight", "eyeLookOutLeft"),      # both: looking to the subject's left
    ("eyeLookOutRight", "eyeLookInLeft"),      # both: looking to the subject's right
    ("rightEyeYaw", "leftEyeYaw"), ("rightEyePitch", "leftEyePitch"),
)
MOUTH_PAIRS = tuple((f"{b}Right", f"{b}Left") for b in (
    "mouthSmile", "mouthFrown", "mouthDimple", "mouthStretch", "mouthPress", "mouthLowerDown", "mouthUpperUp",
    "cheekSquint"))
REGIONS = {"eye": EYE_PAIRS, "mouth": MOUTH_PAIRS}


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def geometry(landmarks: np.ndarray, block: int = 4096) -> dict[str, np.ndarray]:
    """Per frame the visible fraction of each side (``{"eye": (N, 2), "mouth": (N, 2)}``, columns right,
    left; NaN where the landmarks cannot tell). ``landmarks``: (N, 478, 3) image-space, NaN rows allowed
    (read ``block`` frames at a time, only the points used: a long track's mapped landmarks stay on disk)."""
    n = len(landmarks)
    out = {"eye": np.full((n, 2), np.nan), "mouth": np.full((n, 2), np.nan)}
    if np.ndim(landmarks) != 3 or landmarks.shape[1] <= max(NEEDED) or landmarks.shape[2] < 3:
        return out
    for a in range(0, n, block):
        part = _fractions(np.asarray(landmarks[a:a + block][:, list(NEEDED), :3], np.float64))
        for region in out:
            out[region][a:a + block] = part[region]
    return out


def _fractions(lm: np.ndarray) -> dict[str, np.ndarray]:
    """``geometry`` of (N, len(NEEDED), 3) points, in ``NEEDED`` order."""
    at = {k: i for i, k in enumerate(NEEDED)}
    n = len(lm)
    out = {"eye": np.full((n, 2), np.nan), "mouth": np.full((n, 2), np.nan)}
    p2 = lm[:, :, :2]
    axis = p2[:, at[EYE_CORNERS[0][0]]] - p2[:, at[EYE_CORNERS[1][0]]]  # left outer -> right outer corner
    length = np.linalg.norm(axis, axis=1)
    with np.errstate(all="ignore"):
        u = axis / length[:, None]
        s = np.einsum("nkd,nd->nk", p2, u)                              # + towards the subject's right

    def fraction(outer, inner, occluders, side):
        width = np.linalg.norm(lm[:, at[outer]] - lm[:, at[inner]], axis=1)
        occ = s[:, [at[k] for k in occluders]]
        margin = s[:, at[outer]] - occ.max(1) if side == 0 else occ.min(1) - s[:, at[outer]]
        with np.errstate(all="ignore"):
            f = margin / width
        ok = np.isfinite(f) & (width > 1e-3 * np.maximum(length, 1e-9)) & (length > 1e-6)
        return np.where(ok, f, np.nan)

    for side in (0, 1):
        outer, inner = EYE_CORNERS[side]
        out["eye"][:, side] = fraction(outer, inner, NOSE_RIDGE, side)
        out["mouth"][:, side] = fraction(MOUTH_CORNERS[side], LIP_CENTRE, LIP_MIDLINE, side)
    return out


def _runs(present: np.ndarray, cuts=()) -> list[tuple[int, int]]:
    """(start, stop) of each run of consecutive True frames, split where a shot starts (``cuts``)."""
    d = np.diff(np.concatenate([[0], present.astype(np.int8), [0]]))
    runs = []
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        edges = [int(a), *[int(c) for c in cuts if a < c < b], int(b)]
        runs += list(zip(edges, edges[1:]))
    return runs


def _smooth(w: np.ndarray, present: np.ndarray, sigma: float, cuts=()) -> np.ndarray:
    """Centred Gaussian of each column within each run of ``present`` frames (edges renormalised)."""
    if sigma <= 0:
        return w
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    out = w.copy()
    for a, b in _runs(present, cuts):
        for j in range(w.shape[1]):
            x = w[a:b, j]
            num = np.convolve(np.pad(x, r), k, mode="valid")
            den = np.convolve(np.pad(np.ones_like(x), r), k, mode="valid")
            out[a:b, j] = num / den
    return out


@dataclass
class Visibility:
    """Per frame the visibility weight of each side: ``eye`` and ``mouth`` (N, 2), columns right, left,
    in [0, 1] (1 where the face is absent or the landmarks cannot tell); ``present`` (N,) bool; ``cuts``:
    the frames that start a shot (a person's track may span several: nothing is smoothed or held across)."""
    eye: np.ndarray
    mouth: np.ndarray
    present: np.ndarray
    cuts: tuple = ()

    def region(self, name: str) -> np.ndarray:
        return self.eye if name == "eye" else self.mouth

    def inferred(self) -> dict[str, np.ndarray]:
        """Per side (``right_eye``, ``left_eye``, ``right_mouth``, ``left_mouth``) the (N,) bool frames
        where it is inferred (weight below ``INFERRED_BELOW``)."""
        return {f"{side}_{region}": self.present & (self.region(region)[:, j] < INFERRED_BELOW)
                for region in REGIONS for j, side in enumerate(SIDES)}

    def report(self) -> dict:
        """``{"inferred": {side: [[first, last], ...]}, "frames_inferred": n}``: 0-based clip frames,
        both included, where a side's values came from the other side or its last seen value."""
        masks = self.inferred()
        return {"inferred": {k: frame_ranges(m) for k, m in masks.items()},
                "frames_inferred": int(np.logical_or.reduce(list(masks.values())).sum())}


def frame_ranges(mask: np.ndarray) -> list[list[int]]:
    """[[first, last], ...] (both included) of the True runs of ``mask``."""
    return [[int(a), int(b) - 1] for a, b in _runs(np.asarray(mask, bool))]


def weights(landmarks: np.ndarray, yaw: np.ndarray, present: np.ndarray | None = None,
            smooth_frames: float = SMOOTH_FRAMES, cuts=()) -> Visibility:
    """The visibility weights of one track over the clip: ``landmarks`` (N, 478, 3) (NaN where absent),
    ``yaw`` (N,) radians (pose.py's convention: > 0 the subject turns to their left), ``present`` (N,)."""
    n = len(yaw)
    frac = geometry(landmarks) if len(landmarks) == n else {k: np.full((n, 2), np.nan) for k in REGIONS}
    return _weights(frac, yaw, present, smooth_frames, cuts)


def _weights(frac: dict[str, np.ndarray], yaw, present, smooth_frames: float = SMOOTH_FRAMES,
             cuts=()) -> Visibility:
    yaw = np.asarray(yaw, np.float64)
    present = np.isfinite(yaw) if present is None else np.asarray(present, bool)
    deg = np.degrees(yaw)
    away = np.stack([-deg, deg], axis=1)            # how far each side turns away from the camera
    out = {}
    for region in REGIONS:
        f = frac[region]
        g = _smoothstep(f, *GEOMETRY_RAMP[region])
        y = 1.0 - _smoothstep(np.where(np.isfinite(away), away, np.inf), *YAW_RAMP[region])
        w = np.where(np.isfinite(f), np.maximum(g, y), 1.0)
        w = np.where(present[:, None], w, 1.0)
        out[region] = np.clip(_smooth(w, present, smooth_frames, cuts), 0.0, 1.0)
    return Visibility(out["eye"], out["mouth"], present, tuple(int(c) for c in cuts))


def for_track(tracks, track) -> Visibility:
    """``weights`` of one track (``io.tracks.Track``) of ``tracks``, dense over the clip."""
    n = tracks.frame_count
    present = np.zeros(n, bool)
    present[track.frames] = True
    yaw = np.full(n, np.nan)
    yaw[track.frames] = np.asarray(track.rotation, np.float64)[:, 0]
    frac = {k: np.full((n, 2), np.nan) for k in REGIONS}
    if len(track.landmarks) == len(track.frames):          # the track's own frames only: no dense copy
        for k, v in geometry(track.landmarks).items():
            frac[k][track.frames] = v
    return _weights(frac, yaw, present, cuts=getattr(tracks, "cuts", ()) or ())


def _hold(values: np.ndarray, seen: np.ndarray, present: np.ndarray, cuts=()) -> np.ndarray:
    """Per frame the last value where ``seen`` (within the same run of ``present`` frames and shot), else NaN."""
    out = np.full(len(values), np.nan)
    for a, b in _runs(present, cuts):
        ok = seen[a:b] & np.isfinite(values[a:b])
        idx = np.where(ok, np.arange(a, b), -1)
        idx = np.maximum.accumulate(idx)
        out[a:b] = np.where(idx >= 0, values[np.maximum(idx, 0)], np.nan)
    return out


def correct(channels: dict[str, np.ndarray], vis: Visibility,
            regions: dict[str, tuple] | None = None) -> dict[str, np.ndarray]:
    """``channels`` (name -> (N,) values, ARKit names and the gaze angles) with each hidden side's
    values inferred (the module's rule); channels not named in ``regions`` (default ``REGIONS``: region
    -> (right name, left name) pairs) are returned unchanged."""
    out = dict(channels)
    for region, pairs in (REGIONS if regions is None else regions).items():
        w = vis.region(region)
        seen = w >= SEEN_FROM
        for right, left in pairs:
            if right not in channels or left not in channels:
                continue
            raw = (np.asarray(channels[right], np.float64), np.asarray(channels[left], np.float64))
            for j, name in enumerate((right, left)):
                own, other = raw[j], raw[1 - j]
                wo, wt = w[:, j], w[:, 1 - j]
                hold = _hold(own, seen[:, j], vis.present, vis.cuts)
                fallback = np.where(np.isfinite(other), 0.5 * (own + other), own)
                hold = np.where(np.isfinite(hold), hold, fallback)
                sub = np.where(np.isfinite(other), wt * other + (1 - wt) * hold, hold)
                new = wo ** 2 * own + (1 - wo ** 2) * sub     # a half-seen side counts a quarter
                out[name] = np.where(np.isfinite(own) & (wo < 1.0), new, own)
    return out
