"""Tracks -> people, and the casting tools built on them (numpy, cv2; no bpy).

While a clip is tracked, a ``Collector`` (the tracker's ``observer``: told each face once its head pose is known,
with the frame being tracked, so there is no second pass over the clip) keeps a few face chips per track; after tracking they are embedded
(``identity.FaceEmbedder``) and the tracks grouped into people (``people.cluster``, average linkage at
``people.DEFAULT_THRESHOLD``): ``Tracks.people``, the tracks file's ``people`` table (docs/tracks-format.md).
``find_people`` does the same for tracks already saved, decoding only the frames it needs.

Which frames are embedded: never every frame. A track is cut into ``SAMPLES_PER_TRACK`` runs of frames and each
run gives its best frame by ``frame_scores`` (landmark presence x face size, saturating at ``FULL_SIZE_PX``,
x cos(yaw) x cos(pitch)), among the frames dlib's model embeds reliably: presence >= ``MIN_PRESENCE``, |yaw| and
|pitch| <= ``MAX_TURN`` (43 degrees), a face >= ``MIN_FACE_PX`` tall (``reliable``). The runs are found while the
track grows (``RunChooser``: blocks of frames whose size doubles as the track gets longer, so at most
4 x SAMPLES_PER_TRACK + 1 chips per face are held), and the same chooser replayed on a saved track picks the same
frames. Spreading the samples keeps one stretch of the track (an occlusion, motion blur, one expression) from
deciding alone; the five best-scored frames are mostly neighbours, nearly one sample. (On the hamilton clip every
selection tried puts the performer's far shot within 0.025 of the threshold from his close-ups:
models/face_embedding.md.) A chosen frame whose chip is too flat to say anything (the inner face's grey-level
standard deviation under ``MIN_CONTRAST``: a face in the dark background of a stage shot) is left out before
the model runs. When no two tracks could be one person (a single track, or tracks all on screen together) nothing
is embedded at all and each track is a person of its own: the identity model is not even loaded.

A track with no reliable frame (only near-profiles, dark, tiny or doubtful faces) gets no embedding and so is
a person of its own: such embeddings sit close to each other whoever the person is (on the hamilton clip the
profile of a one-frame background fragment lies 0.47 from the first lady's profile, nearer than the performer's
own shots lie to each other), so joining them would cast the wrong actor. The user merges those by hand
(``merge``, ``cli.py people --merge``).

People are numbered P1, P2, ... largest first when found; ``merge`` keeps the first id given and ``split`` gives
the split-off tracks the next free number, so the ids a casting names stay valid after edits.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable, Sequence

import cv2
import numpy as np

from ..errors import InputError
from ..io.tracks import EMBEDDING_SIZE, Person, Sample, Thumbnail, Track, Tracks
from . import people as people_mod

SAMPLES_PER_TRACK = 5
MIN_PRESENCE = 0.8
MAX_TURN = 0.75            # radians of |yaw| and |pitch| (43 degrees)
MIN_FACE_PX = 32.0         # landmark box side
FULL_SIZE_PX = 100.0       # a face this tall fills dlib's 150 px chip (padding 0.25): larger adds nothing
MIN_CONTRAST = 8.0         # grey-level standard deviation of the chip's inner face (0..255)
THUMB_PX = 160             # contact sheet tile
PENDING_CHIPS = 512        # chips held for embedding (34 MB) before they are embedded on the way


def _score_parts(box, presence, rotation) -> tuple[np.ndarray, np.ndarray]:
    """Per frame the score (presence x size x cos(yaw) x cos(pitch), 0..1) and whether the frame is reliable."""
    box = np.asarray(box, np.float64).reshape(-1, 4)
    rot = np.asarray(rotation, np.float64).reshape(-1, 3)
    presence = np.nan_to_num(np.asarray(presence, np.float64).reshape(-1))
    side = np.nan_to_num(np.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]))
    finite = np.isfinite(rot[:, :2]).all(axis=1)
    yaw, pitch = np.where(finite, rot[:, 0], np.pi / 2), np.where(finite, rot[:, 1], np.pi / 2)
    score = np.clip(presence, 0, 1) * np.clip(side / FULL_SIZE_PX, 0, 1) * np.clip(np.cos(yaw), 0, 1) \
        * np.clip(np.cos(pitch), 0, 1)
    ok = finite & (presence >= MIN_PRESENCE) & (np.maximum(np.abs(yaw), np.abs(pitch)) <= MAX_TURN) \
        & (side >= MIN_FACE_PX)
    return score, ok


def _score(box, presence, rotation) -> float:
    """One frame's score, -1 where it is not reliable: what ``RunChooser`` is fed, while tracking and when saved
    tracks are embedded again (plain floats, the same arithmetic both times)."""
    x0, y0, x1, y1 = (float(v) for v in box)
    yaw, pitch = float(rotation[0]), float(rotation[1])
    presence = float(presence)
    side = max(x1 - x0, y1 - y0)
    if not (math.isfinite(yaw) and math.isfinite(pitch) and math.isfinite(side) and math.isfinite(presence)) \
            or presence < MIN_PRESENCE or max(abs(yaw), abs(pitch)) > MAX_TURN or side < MIN_FACE_PX:
        return -1.0
    return min(presence, 1.0) * min(side / FULL_SIZE_PX, 1.0) * math.cos(yaw) * math.cos(pitch)


def _scores(box, presence, rotation) -> np.ndarray:
    """The score of each frame (``_score``), -1 where it is not reliable."""
    return np.array([_score(b, p, r) for b, p, r in zip(box, presence, rotation)], np.float64)


def frame_scores(track: Track) -> np.ndarray:
    """(K,) how well each frame of ``track`` shows the face, 0..1: presence x size x cos(yaw) x cos(pitch)."""
    return _score_parts(track.box, track.presence, track.rotation)[0]


def reliable(track: Track) -> np.ndarray:
    """(K,) bool: frames whose face the identity model embeds reliably (before the chip's contrast check)."""
    return _score_parts(track.box, track.presence, track.rotation)[1]


class RunChooser:
    """The best frame of each of ``k`` runs of a track, chosen while the track grows (its length unknown).

    ``push(row, score)`` (score < 0: not usable) returns ``(keep, dropped)``: whether this row is now the best of
    its block (cut its chip now) and the rows no longer kept (drop their chips). Rows are gathered in blocks of
    ``size`` frames, each keeping its best; when there are 4k blocks, neighbours merge (``size`` doubles), so at
    most 4k + 1 rows are kept. ``chosen()``: the track cut into ``k`` equal runs, each block in the run of its
    middle frame, the best row of each run (ties: the earliest); a track of up to 4k frames gets exactly the best
    of each equal run."""

    def __init__(self, k: int = SAMPLES_PER_TRACK):
        self.k = max(1, int(k))
        self.size = 1
        self.blocks: list[tuple[float, int] | None] = []
        self.best: tuple[float, int] | None = None
        self.count = 0

    def push(self, row: int, score: float) -> tuple[bool, list[int]]:
        dropped: list[int] = []
        keep = score >= 0 and (self.best is None or score > self.best[0])
        if keep:
            if self.best is not None:
                dropped.append(self.best[1])
            self.best = (float(score), int(row))
        self.count += 1
        if self.count == self.size:
            self.blocks.append(self.best)
            self.best, self.count = None, 0
            if len(self.blocks) == 4 * self.k:
                merged = []
                for a, b in zip(self.blocks[0::2], self.blocks[1::2]):
                    win = b if a is None or (b is not None and b[0] > a[0]) else a
                    dropped += [x[1] for x in (a, b) if x is not None and x is not win]
                    merged.append(win)
                self.blocks, self.size = merged, self.size * 2
        return keep, dropped

    def chosen(self) -> list[int]:
        blocks = self.blocks + ([self.best] if self.count else [])
        n = len(self.blocks) * self.size + self.count           # rows pushed
        if n == 0:
            return []
        if self.size == 1:                                      # one row per block: exactly k equal runs
            edges = np.linspace(0, n, min(self.k, n) + 1).round().astype(int)
            runs = np.searchsorted(edges, np.arange(n), side="right") - 1
        else:
            mids = np.minimum(np.arange(len(blocks)) * self.size + self.size / 2, n - 0.5)
            runs = np.floor(mids * self.k / n).astype(int)
        best: dict[int, tuple[float, int]] = {}
        for run, x in zip(runs.tolist(), blocks):
            if x is not None and (run not in best or x[0] > best[run][0]):
                best[run] = x
        return sorted(x[1] for x in best.values())


def choose_frames(track: Track, k: int = SAMPLES_PER_TRACK) -> list[int]:
    """Row indices (into the track's arrays, increasing) of at most ``k`` frames to embed (``RunChooser`` over
    the whole track: what the ``Collector`` picked while it was tracked)."""
    chooser = RunChooser(k)
    for row, score in enumerate(_scores(track.box, track.presence, track.rotation)):
        chooser.push(row, score)
    return chooser.chosen() if k > 0 else []


def thumbnail_row(track: Track) -> int:
    """The row of the frame that pictures ``track`` best (reliable frames first, then by score)."""
    score = frame_scores(track) + np.where(reliable(track), 1.0, 0.0)
    return int(np.argmax(score)) if len(track) else 0


def _thumb_key(track: Track) -> tuple[float, float]:
    row = thumbnail_row(track)
    return float(reliable(track)[row]), float(frame_scores(track)[row])


def thumbnail_for(tracks: Tracks, track_ids: Sequence[int]) -> Thumbnail | None:
    """The thumbnail of a person made of these tracks: the best-pictured frame over all of them."""
    parts = [tracks.track(t) for t in track_ids]
    parts = [t for t in parts if len(t)]
    if not parts:
        return None
    best = max(parts, key=_thumb_key)
    row = thumbnail_row(best)
    return Thumbnail(best.id, int(best.frames[row]), np.asarray(best.box[row], np.float32).copy())


def contrast(chip_rgb: np.ndarray) -> float:
    """Grey-level standard deviation of a 150 px chip's inner face (eyes to chin, cheek to cheek)."""
    grey = cv2.cvtColor(np.ascontiguousarray(chip_rgb), cv2.COLOR_RGB2GRAY)
    return float(grey[40:130, 35:115].std())


def crop(image: np.ndarray, box, size: int = THUMB_PX) -> np.ndarray:
    """A ``size`` px square crop around a face box (1.6 x its larger side; black outside the image)."""
    x0, y0, x1, y1 = (float(v) for v in box)
    side = max(x1 - x0, y1 - y0, 1.0) * 1.6
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    scale = size / side
    m = np.array([[scale, 0, size / 2 - scale * cx], [0, scale, size / 2 - scale * cy]], np.float64)
    return cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def _chip(image: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """The RGB 150 px identity chip of a face of a BGR frame (``FaceEmbedder.chip`` without its model)."""
    from .identity import face_chip, five_points
    return cv2.cvtColor(face_chip(image, five_points(landmarks)), cv2.COLOR_BGR2RGB)


def joinable(tracks: Tracks) -> bool:
    """Whether any two tracks could be one person (they share no frame)."""
    if len(tracks.tracks) < 2:
        return False
    over = people_mod.overlapping([t.frames for t in tracks.tracks])
    return not over[~np.eye(len(over), dtype=bool)].all()


class _Embedding:
    """Chips -> embeddings with the contrast check, the model loaded on first use; counts for ``stats``."""

    def __init__(self, embedder=None):
        self.embedder = embedder
        self.done = self.dropped = 0
        self.seconds = 0.0
        # the chip: the embedder's own (a scripted one in tests), else FaceEmbedder.chip's geometry without a model
        self.chip = getattr(embedder, "chip", None) or _chip

    def __call__(self, chips: list[np.ndarray]) -> list[np.ndarray | None]:
        t0 = time.perf_counter()
        keep = [i for i, c in enumerate(chips) if contrast(c) >= MIN_CONTRAST]
        out: list[np.ndarray | None] = [None] * len(chips)
        if keep:
            if self.embedder is None:
                from .identity import FaceEmbedder
                self.embedder = FaceEmbedder()
            for start in range(0, len(keep), 32):
                part = keep[start:start + 32]
                for i, e in zip(part, self.embedder.embed_chips(np.stack([chips[i] for i in part]))):
                    out[i] = np.asarray(e, np.float32)
        self.done += len(keep)
        self.dropped += len(chips) - len(keep)
        self.seconds += time.perf_counter() - t0
        return out


class Collector:
    """Identity chips of the faces being tracked, a few per track (``RunChooser``), cut from the frames the
    tracker works on: the tracker's ``observer`` (``FaceTracker.observer``), told each face once its head pose is
    known (``face``) and each track's end (``end``: its chosen chips then wait for the model, at most
    ``PENDING_CHIPS`` of them before they are embedded on the way). ``finish(tracks)`` embeds them and gives each
    final track its samples. ``embedder``: a ``FaceEmbedder`` (default: the bundled model, opened only if
    something is embedded)."""

    def __init__(self, embedder=None, k: int = SAMPLES_PER_TRACK):
        self.k = int(k)
        self.embedding = _Embedding(embedder)
        self.live: dict[int, dict] = {}
        self.pending: list[tuple[int, tuple, np.ndarray]] = []      # (frame, box, chip)
        self.samples: list[tuple[int, tuple, np.ndarray]] = []      # (frame, box, embedding)
        self.chips = 0
        self.seconds = 0.0
        self.error = None           # a ModelError met while embedding on the way: raised by ``finish``

    def face(self, track_id: int, frame: int, box, presence, rotation, image: np.ndarray,
             landmarks: np.ndarray) -> None:
        t0 = time.perf_counter()
        e = self.live.get(track_id)
        if e is None:
            e = self.live[track_id] = {"chooser": RunChooser(self.k), "chips": {}, "rows": 0}
        row = e["rows"]
        e["rows"] = row + 1
        keep, dropped = e["chooser"].push(row, _score(box, presence, rotation))
        for r in dropped:
            e["chips"].pop(r, None)
        if keep:
            e["chips"][row] = (int(frame), tuple(np.asarray(box, np.float32).tolist()),
                               self.embedding.chip(image, landmarks))
            self.chips += 1
        self.seconds += time.perf_counter() - t0

    def end(self, track_id: int) -> None:
        e = self.live.pop(track_id, None)
        if e is None:
            return
        self.pending += [e["chips"][r] for r in e["chooser"].chosen() if r in e["chips"]]
        if len(self.pending) >= PENDING_CHIPS:
            self._embed()

    def _embed(self) -> None:
        from ..errors import ModelError
        if self.pending and self.error is None:
            try:
                embs = self.embedding([c for _, _, c in self.pending])
            except ModelError as exc:            # tracking goes on; the tracks come without people
                self.error = exc
            else:
                self.samples += [(f, b, e) for (f, b, _), e in zip(self.pending, embs) if e is not None]
        self.pending = []

    def finish(self, tracks: Tracks, stats: dict | None = None) -> dict[int, list[Sample]]:
        """The samples of each final track (matched by frame and box); nothing is embedded when no two tracks
        could be one person."""
        for tid in list(self.live):
            self.end(tid)
        if joinable(tracks) or self.samples:
            self._embed()
        self.pending = []
        if self.error is not None:
            raise self.error
        where = {}
        for t in tracks.tracks:
            for f, b in zip(t.frames.tolist(), np.asarray(t.box, np.float32).tolist()):
                where[(f, tuple(b))] = t.id
        out: dict[int, list[Sample]] = {t.id: [] for t in tracks.tracks}
        for f, b, emb in self.samples:
            tid = where.get((f, b))
            if tid is not None:
                out[tid].append(Sample(tid, f, emb))
        for t in tracks.tracks:                  # a final track made of several tracked ones: k of theirs
            s = sorted(out[t.id], key=lambda x: x.frame)
            if len(s) > self.k:
                at = np.linspace(0, len(s) - 1, self.k).round().astype(int)
                s = [s[i] for i in at]
            out[t.id] = s
        if stats is not None:
            stats.update(embeddings=self.embedding.done, dropped=self.embedding.dropped, chips=self.chips,
                         observe_seconds=self.seconds, embed_seconds=self.embedding.seconds,
                         seconds=self.seconds + self.embedding.seconds)
        return out


def embed_tracks(tracks: Tracks, source=None, embedder=None, k: int = SAMPLES_PER_TRACK,
                 progress: Callable | None = None, stats: dict | None = None) -> dict[int, list[Sample]]:
    """Identity samples of every track of saved tracks (``choose_frames``: the frames the ``Collector`` would
    have picked), from one pass over the source up to the last frame needed (``FrameSource.frames_at``).

    ``source``: the clip's ``FrameSource`` (default: opened from ``tracks.source``); ``embedder``: a
    ``FaceEmbedder`` (default: the bundled model). ``stats`` gets ``embeddings``, ``dropped`` (chips too flat),
    ``seconds`` (all of it), ``embed_seconds`` (chips and the model) and ``decode_seconds``."""
    from ..progress import Cancelled, Progress
    t_start = time.perf_counter()
    if source is None:
        from ..io.video import open_source
        source = open_source(tracks.source)
    want: dict[int, list[tuple[Track, int]]] = {}
    for track in tracks.tracks:
        for row in choose_frames(track, k):
            want.setdefault(int(track.frames[row]), []).append((track, row))
    embedding = _Embedding(embedder)
    out: dict[int, list[Sample]] = {t.id: [] for t in tracks.tracks}
    t_embed = 0.0
    last = max(want, default=-1)
    for frame in source.frames_at(want):
        t0 = time.perf_counter()
        owners = want[frame.index]
        embs = embedding([embedding.chip(frame.image, track.landmarks[row]) for track, row in owners])
        for (track, _), e in zip(owners, embs):
            if e is not None:
                out[track.id].append(Sample(track.id, frame.index, e))
        t_embed += time.perf_counter() - t0
        if progress is not None:
            event = Progress("people", frame.index + 1, last + 1, time.perf_counter() - t_start)
            if progress(event) is False:
                raise Cancelled("cancelled")
    total = time.perf_counter() - t_start
    if stats is not None:
        stats.update(embeddings=embedding.done, dropped=embedding.dropped, seconds=total, embed_seconds=t_embed,
                     decode_seconds=total - t_embed)
    return out


def group(tracks: Tracks, samples: dict[int, list[Sample]],
          threshold: float = people_mod.DEFAULT_THRESHOLD) -> list[Person]:
    """The tracks grouped into people by their samples (``people.people``: tracks sharing a frame never one
    person), numbered P1, P2, ... largest first."""
    ids = [t.id for t in tracks.tracks]
    emb = [np.asarray([s.embedding for s in samples.get(i, [])], np.float64).reshape(-1, EMBEDDING_SIZE)
           for i in ids]
    found = people_mod.people(ids, [t.frames for t in tracks.tracks], emb, threshold)
    out = []
    for n, p in enumerate(found, 1):
        members = sorted(p.tracks, key=lambda t: (int(tracks.track(t).frames[0]) if len(tracks.track(t)) else -1, t))
        out.append(Person(f"P{n}", members, int(p.frames), [s for t in members for s in samples.get(t, [])],
                          thumbnail_for(tracks, members)))
    return out


def find_people(tracks: Tracks, source=None, *, embedder=None, threshold: float = people_mod.DEFAULT_THRESHOLD,
                k: int = SAMPLES_PER_TRACK, progress: Callable | None = None,
                stats: dict | None = None) -> list[Person]:
    """Embed (``embed_tracks``; nothing when no two tracks could be one person) and group (``group``) saved
    tracks; sets and returns ``tracks.people`` (replacing any table there, user edits included)."""
    if joinable(tracks):
        samples = embed_tracks(tracks, source, embedder, k, progress=progress, stats=stats)
    else:
        samples = {t.id: [] for t in tracks.tracks}
    tracks.people = group(tracks, samples, threshold)
    return tracks.people


# ---- edits -----------------------------------------------------------------------------------------------

def _shared_frame(tracks: Tracks, a: Sequence[int], b: Sequence[int]) -> tuple[int, int, int] | None:
    for i in a:
        for j in b:
            common = np.intersect1d(tracks.track(i).frames, tracks.track(j).frames)
            if len(common):
                return i, j, int(common[0])
    return None


def _ordered(tracks: Tracks, ids) -> list[int]:
    return sorted(ids, key=lambda t: (int(tracks.track(t).frames[0]) if len(tracks.track(t)) else -1, t))


def merge(tracks: Tracks, person_ids: Sequence[str]) -> Person:
    """Make these people one, under the first id given (the others' ids go); InputError when two of their
    tracks share a frame (one person is one face per frame) or an id is unknown. Returns the person."""
    ids = [str(p).upper() for p in person_ids]
    if len(ids) < 2:
        raise InputError(f"give two or more people to merge, got {', '.join(ids) or 'none'}")
    if len(set(ids)) != len(ids):
        raise InputError(f"a person is given twice: {', '.join(ids)}")
    people = [tracks.person(p) for p in ids]
    for n, a in enumerate(people):
        for b in people[n + 1:]:
            hit = _shared_frame(tracks, a.tracks, b.tracks)
            if hit is not None:
                raise InputError(f"{a.id} and {b.id} cannot be one person: their tracks {hit[0]} and {hit[1]} are "
                                 f"both on frame {hit[2]}")
    keep = people[0]
    keep.tracks = _ordered(tracks, [t for p in people for t in p.tracks])
    keep.frames = sum(p.frames for p in people)
    keep.samples = [s for t in keep.tracks for p in people for s in p.samples if s.track == t]
    keep.thumbnail = thumbnail_for(tracks, keep.tracks)
    gone = {p.id for p in people[1:]}
    tracks.people = sorted((p for p in tracks.people if p.id not in gone), key=lambda p: p.number)
    return keep


def split(tracks: Tracks, person_id: str, track_ids: Sequence[int]) -> Person:
    """Take tracks ``track_ids`` out of person ``person_id`` into a new person (the next free number);
    InputError when a track is not that person's or all of them would go. Returns the new person."""
    person = tracks.person(person_id)
    moved = [int(t) for t in track_ids]
    if not moved:
        raise InputError(f"give the tracks to split off {person.id} (its tracks: {', '.join(map(str, person.tracks))})")
    alien = [t for t in moved if t not in person.tracks]
    if alien:
        raise InputError(f"track {alien[0]} is not {person.id}'s (its tracks: {', '.join(map(str, person.tracks))})")
    stay = [t for t in person.tracks if t not in moved]
    if not stay:
        raise InputError(f"tracks {', '.join(map(str, moved))} are all of {person.id}: nothing would be left to split "
                         f"from (split off fewer tracks)")
    new = Person(f"P{max(p.number for p in tracks.people) + 1}", _ordered(tracks, set(moved)), 0,
                 [s for s in person.samples if s.track in moved])
    new.frames = sum(len(tracks.track(t)) for t in new.tracks)
    new.thumbnail = thumbnail_for(tracks, new.tracks)
    person.tracks = stay
    person.frames -= new.frames
    person.samples = [s for s in person.samples if s.track not in moved]
    if person.thumbnail is None or person.thumbnail.track not in stay:
        person.thumbnail = thumbnail_for(tracks, stay)
    tracks.people = sorted([*tracks.people, new], key=lambda p: p.number)
    return new


# ---- listing and the contact sheet ----------------------------------------------------------------------

def shots(tracks: Tracks, person: Person) -> list[tuple[int, int, int]]:
    """(shot number from 1, first frame, last frame) of each shot the person is in, frames of their tracks."""
    cuts = np.asarray(tracks.cuts, np.int64)
    spans: dict[int, list[int]] = {}
    for tid in person.tracks:
        frames = tracks.track(tid).frames
        if not len(frames):
            continue
        shot = np.searchsorted(cuts, frames, side="right")
        for s in np.unique(shot):
            f = frames[shot == s]
            lo, hi = spans.get(int(s) + 1, [int(f[0]), int(f[-1])])
            spans[int(s) + 1] = [min(lo, int(f[0])), max(hi, int(f[-1]))]
    return [(s, lo, hi) for s, (lo, hi) in sorted(spans.items())]


def _ranges(spans) -> str:
    return ", ".join(f"{lo}-{hi}" if hi > lo else f"{lo}" for _, lo, hi in spans)


def ranked(tracks: Tracks) -> list[Person]:
    """The people, the main person first, then by frames (ties: by number)."""
    return sorted(tracks.require_people(), key=lambda p: (-p.frames, p.number))


def describe(tracks: Tracks) -> list[str]:
    """One line per person (main first): id, frames, tracks, shots."""
    main = tracks.main_person()
    width = max((len(p.id) for p in tracks.require_people()), default=2)
    embedded = any(p.samples for p in tracks.people)        # (nothing is embedded when no one could join)
    lines = []
    for p in ranked(tracks):
        sp = shots(tracks, p)
        tr = f"track{'s' if len(p.tracks) > 1 else ''} {', '.join(map(str, p.tracks))}"
        fr = f"{p.frames:>5} frame{'s' if p.frames != 1 else ' '}"
        one = len(sp) == 1 and sp[0][1] == sp[0][2]
        sh = f"shot{'s' if len(sp) > 1 else ''} {', '.join(str(s) for s, _, _ in sp)} " \
             f"(frame{'' if one else 's'} {_ranges(sp)})"
        tail = ", main" if main is not None and p.id == main.id else ""
        emb = "" if p.samples or not embedded else ", no reliable embedding"
        lines.append(f"{p.id:<{width}} {fr}  {tr}; {sh}{tail}{emb}")
    return lines


def thumbnail_images(tracks: Tracks, people: list[Person], source=None) -> dict[str, np.ndarray]:
    """Per person id its thumbnail crop (BGR), decoded from the source (the frames up to the last thumbnail's);
    the contact sheet and the sidebar's faces use it."""
    out, need = {}, {}
    for p in people:
        th = p.thumbnail if p.thumbnail is not None else thumbnail_for(tracks, p.tracks)
        if th is not None:
            need.setdefault(th.frame, []).append((p.id, th.box))
    if need:
        if source is None:
            from ..io.video import open_source
            try:
                source = open_source(tracks.source)
            except InputError as exc:
                raise InputError(f"the contact sheet needs the clip's frames: {exc}") from None
        for frame in source.frames_at(need):
            for pid, box in need[frame.index]:
                out[pid] = crop(frame.image, box)
    return out


def contact_sheet(tracks: Tracks, source=None, columns: int = 5) -> np.ndarray:
    """The people's contact sheet (BGR image): per person (main first) its thumbnail, id, frames and shots."""
    people = ranked(tracks)
    images = thumbnail_images(tracks, people, source)
    main = tracks.main_person()
    cols = max(1, min(columns, len(people)))
    rows = max(1, -(-len(people) // cols))
    label_h, pad = 52, 6
    tile_w, tile_h = THUMB_PX + 2 * pad, THUMB_PX + label_h + 2 * pad
    sheet = np.full((rows * tile_h, cols * tile_w, 3), 40, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    if not people:
        cv2.putText(sheet, "no face found", (pad + 2, tile_h // 2), font, 0.5, (235, 235, 235), 1, cv2.LINE_AA)
    for n, p in enumerate(people):
        y, x = (n // cols) * tile_h + pad, (n % cols) * tile_w + pad
        img = images.get(p.id)
        if img is not None:
            sheet[y:y + THUMB_PX, x:x + THUMB_PX] = img
        colour = (80, 220, 255) if main is not None and p.id == main.id else (235, 235, 235)
        title = p.id + ("  main" if main is not None and p.id == main.id else "")
        cv2.putText(sheet, title, (x + 2, y + THUMB_PX + 17), font, 0.55, colour, 1, cv2.LINE_AA)
        sp = shots(tracks, p)
        cv2.putText(sheet, f"{p.frames} frame{'s' if p.frames != 1 else ''}, {len(sp)} shot{'s' if len(sp) != 1 else ''}",
                    (x + 2, y + THUMB_PX + 33), font, 0.4, (220, 220, 220), 1, cv2.LINE_AA)
        text = f"shot{'s' if len(sp) != 1 else ''} " + ", ".join(str(s) for s, _, _ in sp)
        text += "  tracks " + ",".join(map(str, p.tracks))
        while cv2.getTextSize(text, font, 0.35, 1)[0][0] > THUMB_PX and len(text) > 4:
            text = text[:-4] + "..."
        cv2.putText(sheet, text, (x + 2, y + THUMB_PX + 47), font, 0.35, (190, 190, 190), 1, cv2.LINE_AA)
    return sheet


def write_contact_sheet(tracks: Tracks, path, source=None) -> Path:
    """Write the contact sheet PNG atomically (``io/atomic.py``); OutputError when it cannot be written."""
    from ..errors import OutputError
    from ..io import atomic
    path = Path(path)
    image = contact_sheet(tracks, source)
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OutputError(f"cannot write {path}: PNG encoding failed")
    return atomic.write_bytes(path, data.tobytes())        # OutputError when it cannot be written
