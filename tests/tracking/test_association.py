"""Track association on scripted boxes (no models, no images), and FaceTracker driven by fake models."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.channels import ARKIT_52
from mimic.addon.tracking.association import TrackAssociator
from mimic.addon.tracking.detection import Detection, box_iou
from mimic.addon.tracking.estimators import Estimator
from mimic.addon.tracking.landmarker import LandmarkResult
from mimic.addon.tracking.tracker import FaceTracker, TrackerOptions


def box(x, y, side=100.0):
    return np.array([x, y, x + side, y + side], np.float64)


A, B = box(100, 100), box(400, 100)


def run(script, cuts=(), interval=15, assoc=None):
    """Drive an associator the way FaceTracker does, over ``script`` (per frame: the faces' boxes).

    A live track is followed to the scripted face that overlaps its last box most (as the landmark
    model, cropping around the previous landmarks, would find it), or lost when none overlaps; the
    detector (when the associator asks for it, every ``interval`` frames or at a cut) finds every
    scripted face. Returns the per-frame associations."""
    assoc = assoc or TrackAssociator()
    out = []
    for index, faces in enumerate(script):
        cut = index in cuts
        assoc.start(index, cut)
        for tid in assoc.live_ids():
            last = next(t.box for t in assoc.active if t.id == tid)
            ious = [box_iou(last, f) for f in faces]
            assoc.follow(tid, faces[int(np.argmax(ious))] if ious and max(ious) > 0 else None)
        if assoc.needs_detection(cut or index % interval == 0):
            for f in faces:
                if assoc.full():
                    break
                if assoc.covered(f) is None:
                    assoc.claim(f)
        out.append(assoc.finish_frame())
    return out


def ids_per_frame(frames):
    return [sorted(f.tracks) for f in frames]


# -- continuation ------------------------------------------------------------------------------------
def test_followed_track_continues_and_detector_box_inside_it_is_the_same_face():
    a = TrackAssociator()
    f0 = a.step(0, detections=[A])
    assert f0.new == [0] and f0.detected == {0} and list(f0.tracks) == [0]
    # followed from its landmarks a little to the right; the detector's box for it (centre inside) is no new face
    f1 = a.step(1, followed={0: A + 8}, detections=[A + 4])
    assert f1.new == [] and f1.matches == [0] and list(f1.tracks) == [0] and f1.detected == set()
    np.testing.assert_array_equal(f1.tracks[0], A + 8)
    assert a.next_id == 1


def test_detected_face_overlapping_a_tracked_one_is_a_duplicate():
    # as in FaceTracker: the detector box is checked by its centre, the fitted landmark box by IoU
    a = TrackAssociator()
    a.step(0, detections=[A])
    a.start(1)
    a.follow(0, A)
    far = box(260, 100)
    assert a.covered(far) is None and a.covered(A + 40) == 0
    assert a.duplicate(A + 15) == 0 and a.claim(A + 15) is None      # IoU 0.57 with A
    assert a.claim(A + 35) == (1, True)                              # IoU 0.27: another face
    f = a.finish_frame()
    assert list(f.tracks) == [0, 1] and f.new == [1] and f.detected == {1}


def test_moving_face_keeps_its_id_by_overlap():
    script = [[box(100 + 6 * i, 100 + 2 * i)] for i in range(40)]
    frames = run(script)
    assert ids_per_frame(frames) == [[0]] * 40
    assert [f.new for f in frames if f.new] == [[0]]
    np.testing.assert_array_equal(frames[-1].tracks[0], script[-1][0])


def test_two_faces_apart_keep_their_ids():
    frames = run([[A, B]] * 30)
    assert ids_per_frame(frames) == [[0, 1]] * 30
    for f in frames:
        np.testing.assert_array_equal(f.tracks[0], A)
        np.testing.assert_array_equal(f.tracks[1], B)


def test_two_faces_crossing_keep_their_ids():
    # A moves right, B (lower) moves left; they pass each other around frame 20
    script = [[box(10 * i, 100), box(400 - 10 * i, 180)] for i in range(41)]
    frames = run(script)
    assert ids_per_frame(frames) == [[0, 1]] * 41
    for f, (a, b) in zip(frames, script):
        np.testing.assert_array_equal(f.tracks[0], a)
        np.testing.assert_array_equal(f.tracks[1], b)


def test_converged_tracks_keep_the_older_id():
    a = TrackAssociator()
    a.step(0, detections=[A, B])
    f1 = a.step(1, followed={0: A, 1: A + 3})    # both followed onto one face
    assert list(f1.tracks) == [0] and f1.ended == [1]
    assert a.live_ids() == [0] and a.dormant == []


# -- lost and found ------------------------------------------------------------------------------------
def test_face_lost_briefly_and_back_at_the_same_place_keeps_its_id():
    script = [[A, B]] * 10 + [[A]] * 5 + [[A, B + 5]] * 10     # B missing for frames 10-14
    frames = run(script, interval=1)
    assert frames[10].lost == [1] and frames[15].revived == [1] and frames[15].new == []
    assert ids_per_frame(frames) == [[0, 1]] * 10 + [[0]] * 5 + [[0, 1]] * 10
    assert frames[15].detected == {1}


@pytest.mark.parametrize("missing, revived", [(14, True), (15, False)])
def test_face_lost_longer_than_max_gap_gets_a_new_id(missing, revived):
    # last seen at frame 9, back at frame 10 + missing: revived while (back - 9) <= max_gap = 15
    script = [[A]] * 10 + [[]] * missing + [[A]] * 3
    frames = run(script)
    back = frames[10 + missing]
    if revived:
        assert back.revived == [0] and back.new == [] and back.ended == []
        assert ids_per_frame(frames[10 + missing:]) == [[0]] * 3
    else:
        assert back.ended == [0] and back.new == [1] and back.revived == []
        assert all(f.ended == [] for f in frames[:10 + missing])
        assert ids_per_frame(frames[10 + missing:]) == [[1]] * 3


def test_face_back_elsewhere_gets_a_new_id():
    frames = run([[A]] * 5 + [[]] * 3 + [[box(300, 150)]] * 3)
    assert frames[8].new == [1] and frames[8].revived == []
    assert ids_per_frame(frames[8:]) == [[1]] * 3


def test_a_cut_ends_every_track():
    script = [[A, B]] * 12
    frames = run(script, cuts={4})
    assert frames[4].cut and sorted(frames[4].ended) == [0, 1]
    assert frames[4].new == [2, 3] and frames[4].revived == []
    assert ids_per_frame(frames) == [[0, 1]] * 4 + [[2, 3]] * 8


def test_a_cut_ends_dormant_tracks_too():
    a = TrackAssociator()
    a.step(0, detections=[A, B])
    f1 = a.step(1, followed={0: A}, detections=[A])       # B lost: dormant
    assert f1.lost == [1] and [t.id for t in a.dormant] == [1]
    f2 = a.step(2, followed={0: A}, detections=[A, B], cut=True)
    assert sorted(f2.ended) == [0, 1] and f2.new == [2, 3] and f2.revived == []


def test_max_faces_caps_new_tracks():
    a = TrackAssociator(max_faces=2)
    f = a.step(0, detections=[A, B, box(250, 250)])
    assert list(f.tracks) == [0, 1] and f.matches == [0, 1, None] and a.next_id == 2


# -- FaceTracker with scripted models -----------------------------------------------------------------------
def face_landmarks(b: np.ndarray) -> np.ndarray:
    """478 landmarks filling box ``b`` (eyes level: outer corners 33 / 263, irises 468 / 473)."""
    g = np.linspace(0.0, 1.0, 22)
    uv = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)[:478]
    uv[33], uv[133], uv[263], uv[362] = (0.2, 0.4), (0.4, 0.4), (0.8, 0.4), (0.6, 0.4)
    uv[468:473], uv[473:478] = (0.3, 0.4), (0.7, 0.4)
    pts = np.zeros((478, 3), np.float32)
    pts[:, 0] = b[0] + uv[:, 0] * (b[2] - b[0])
    pts[:, 1] = b[1] + uv[:, 1] * (b[3] - b[1])
    return pts


class World:
    """Scripted faces per frame, shared by the fake detector and landmark model."""

    def __init__(self, script):
        self.script, self.frame = script, 0
        self.detector_calls: list[int] = []

    def detect(self, image):
        self.detector_calls.append(self.frame)
        out = []
        for b in self.script[self.frame]:
            eyes_y = b[1] + 0.4 * (b[3] - b[1])
            kps = np.array([[b[0] + 30, eyes_y], [b[2] - 30, eyes_y], [0, 0], [0, 0], [0, 0], [0, 0]], float)
            out.append(Detection(b.copy(), kps, 0.9))
        return out

    def landmarks(self, image, roi):
        for b in self.script[self.frame]:
            if b[0] <= roi.cx <= b[2] and b[1] <= roi.cy <= b[3]:
                return LandmarkResult(face_landmarks(b), 0.95)
        return LandmarkResult(np.zeros((478, 3), np.float32), 0.01)


class FakeEstimator(Estimator):
    name = "fake"
    produces = np.ones(len(ARKIT_52), bool)

    def estimate(self, face):
        return np.full(len(ARKIT_52), 0.25, np.float32)


def test_face_tracker_runs_on_injected_models():
    # A throughout; B missing for frames 10-13: while it is lost the detector runs every other frame (12, 14:
    # found again, same id) besides the scheduled runs (0, 15) and the cut (20)
    script = [[A, B]] * 10 + [[A]] * 4 + [[A, B]] * 16
    world = World(script)
    tracker = FaceTracker(FakeEstimator(), TrackerOptions(), detector=world.detect, landmarker=world.landmarks)
    image = np.zeros((360, 640, 3), np.uint8)
    for i in range(len(script)):
        world.frame = i
        tracker.update(i, image, cut=i == 20)
    tracks = tracker.finish()

    assert world.detector_calls == [0, 10, 12, 14, 15, 20]
    assert tracker.stats.detector_frames == 6
    assert [t.id for t in tracks] == [0, 1, 2, 3]
    frames = {t.id: t.frames.tolist() for t in tracks}
    assert frames == {0: list(range(20)), 1: list(range(10)) + list(range(14, 20)),
                      2: list(range(20, 30)), 3: list(range(20, 30))}
    by_id = {t.id: t for t in tracks}
    np.testing.assert_allclose(by_id[0].box, np.tile(A, (20, 1)))
    np.testing.assert_allclose(by_id[3].box, np.tile(B, (10, 1)))
    assert by_id[1].detected.tolist() == [True] + [False] * 9 + [True] + [False] * 5
    assert np.all(by_id[2].coefficients == 0.25) and np.isfinite(by_id[2].rotation).all()


def test_detector_box_of_a_lost_neighbour_is_not_taken_for_the_tracked_face():
    # A tracked; its neighbour N (right of A, overlapping it a little) lost. The detector's box for N has its
    # centre just inside A's box but overlaps N's last box more: not covered, and claiming it revives N
    a = TrackAssociator()
    n = np.array([180.0, 140.0, 260.0, 220.0])
    a.step(0, detections=[A, n])
    a.step(1, followed={0: A, 1: None})                       # N lost: dormant
    a.start(2)
    a.follow(0, A)
    det = np.array([150.0, 130.0, 250.0, 230.0])               # centre (200, 180) inside A = (100..200)
    assert box_iou(det, n) > box_iou(det, A)
    assert a.covered(det) is None and a.revivable(det) == 1
    assert a.claim(det) == (1, False)
    # a box nearer the tracked face than the lost one stays covered
    a2 = TrackAssociator()
    a2.step(0, detections=[A, n])
    a2.step(1, followed={0: A, 1: None})
    a2.start(2)
    a2.follow(0, A)
    assert a2.covered(A + 5) == 0


def _tracker(world, **options):
    return FaceTracker(FakeEstimator(), TrackerOptions(**options), detector=world.detect, landmarker=world.landmarks)


def _drive(tracker, world, cuts=()):
    image = np.zeros((360, 640, 3), np.uint8)
    for i in range(len(world.script)):
        world.frame = i
        tracker.update(i, image, cut=i in cuts)
    return tracker.finish()


def test_fragments_are_left_out_unless_they_fill_their_shot():
    # C shows at frames 15-16 of a 20-frame shot (found at the scheduled run 15): a 2-frame fragment, left
    # out and reported; D fills the whole 3-frame shot 20-22: kept
    C, D = box(300, 200, 60), box(250, 50)
    script = [[A]] * 15 + [[A, C]] * 2 + [[A]] * 3 + [[D]] * 3
    world = World(script)
    tracker = _tracker(world)
    tracks = _drive(tracker, world, cuts=(20,))
    assert {t.id: len(t.frames) for t in tracks} == {0: 20, 2: 3}
    assert tracker.stats.dropped == [(1, 2)]
    # with the rule off, the fragment stays
    world = World(script)
    tracks = _drive(_tracker(world, min_track_frames=1), world, cuts=(20,))
    assert sorted(len(t.frames) for t in tracks) == [2, 3, 20]


class ProfileWorld(World):
    """A near-profile face: the detector's eye keypoints give a 35° roll, and the landmark model confirms
    the face only in crops within 5° of upright (as hamilton's audience shot measured)."""

    def detect(self, image):
        out = super().detect(image)
        for d in out:
            d.keypoints[1, 1] = d.keypoints[0, 1] + np.tan(np.radians(35)) * (d.keypoints[1, 0] - d.keypoints[0, 0])
        return out

    def landmarks(self, image, roi):
        if abs(roi.angle) > np.radians(5):
            return LandmarkResult(np.zeros((478, 3), np.float32), 0.02)
        return super().landmarks(image, roi)


def test_near_profile_face_is_confirmed_in_an_upright_crop():
    world = ProfileWorld([[A]] * 10)
    tracks = _drive(_tracker(world), world)
    assert [len(t.frames) for t in tracks] == [10]
    # without the upright crops (the keypoints' roll and its ±15° neighbours only) it is never confirmed
    from mimic.addon.tracking import roi as roi_mod
    saved = roi_mod.upright
    roi_mod.upright = lambda box: []
    try:
        world = ProfileWorld([[A]] * 10)
        assert _drive(_tracker(world), world) == []
    finally:
        roi_mod.upright = saved


class CollapsingWorld(World):
    """From frame 5 on the landmark model, cropping a tracked face, returns a fit 30 % smaller than the face
    (a profile's landmarks shrinking onto an ear); crops straight from the detector still fit the face."""

    def landmarks(self, image, roi):
        res = super().landmarks(image, roi)
        if self.frame >= 5 and self.frame not in self.detected_frames:
            b = self.script[self.frame][0]
            c, h = (b[:2] + b[2:]) / 2, (b[2:] - b[:2]) * 0.35
            res = LandmarkResult(face_landmarks(np.r_[c - h, c + h]), 0.95)
        return res

    def detect(self, image):
        self.detected_frames.add(self.frame)
        return super().detect(image)


def test_a_tracked_face_never_shrinks_or_grows_by_more_than_the_scale_step_a_frame():
    world = CollapsingWorld([[A]] * 12)
    world.detected_frames = set()
    tracks = _drive(_tracker(world), world)
    sides = np.concatenate([np.maximum(t.box[:, 2] - t.box[:, 0], t.box[:, 3] - t.box[:, 1]) for t in tracks])
    assert np.all(np.abs(sides - 100.0) <= 1e-3)          # every kept row is the face, never the collapsed fit
    # without the check the collapsed fit is taken as the face
    world = CollapsingWorld([[A]] * 12)
    world.detected_frames = set()
    tracks = _drive(_tracker(world, max_scale_step=10.0), world)
    assert np.any(np.concatenate([t.box[:, 2] - t.box[:, 0] for t in tracks]) < 80)


class GhostWorld(World):
    """A steady face A, and a detector box G (a hand, the back of a head) that no crop ever confirms."""

    G = box(400, 200)

    def __init__(self, n):
        super().__init__([[A]] * n)
        self.tries = {}

    def detect(self, image):
        out = super().detect(image)
        eyes_y = self.G[1] + 40
        kps = np.array([[self.G[0] + 30, eyes_y], [self.G[2] - 30, eyes_y], [0, 0], [0, 0], [0, 0], [0, 0]], float)
        return out + [Detection(self.G.copy(), kps, 0.8)]

    def landmarks(self, image, roi):
        if self.G[0] <= roi.cx <= self.G[2] and self.G[1] <= roi.cy <= self.G[3]:
            self.tries[self.frame] = self.tries.get(self.frame, 0) + 1
        return super().landmarks(image, roi)


def test_a_box_that_failed_every_crop_gets_two_crops_until_the_retry_interval():
    world = GhostWorld(40)
    tracker = _tracker(world, redetect_interval=5, retry_interval=12)
    tracks = _drive(tracker, world)
    assert [len(t.frames) for t in tracks] == [40]
    # detector runs at 0, 5, 10, ...: the full search (keypoint crop, 6 neighbours, 6 upright crops) at 0, then
    # two crops at 5 and 10, the full search again at 15 (12 frames after the failure), ...
    full = 1 + len(roi_variants()) + 6
    assert world.tries == {0: full, 5: 2, 10: 2, 15: full, 20: 2, 25: 2, 30: full, 35: 2}


def roi_variants():
    from mimic.addon.tracking import roi as roi_mod
    return roi_mod.variants(roi_mod.Roi(0, 0, 1, 0))


def test_following_faces_two_at_a_time_gives_the_same_tracks_as_one_by_one():
    C, D = box(100, 250, 60), box(400, 260, 50)
    script = [[A, B, C, D]] * 6 + [[A, C, D]] * 3 + [[A, B, C, D]] * 8
    out = {}
    for threads in (1, 2, 3):
        world = World(script)
        tracks = _drive(_tracker(world, follow_threads=threads), world)
        out[threads] = [(t.id, t.frames.tolist(), t.box.tolist()) for t in tracks]
    assert out[1] == out[2] == out[3] and len(out[1]) == 4
