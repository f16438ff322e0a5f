"""Character analysis for ExprGen: what a character's controls do geometrically (bpy layer).

``evaluate_poses`` sets control values, evaluates the mesh through the depsgraph (drivers,
armatures and deform modifiers respected) and reads vertex positions in bulk; ``face_region``
finds the vertices the controls move; ``auto_landmarks`` renders the neutral character from the
front, runs Mimic's own landmark model on the render and back-projects 20 named points onto mesh
vertices; ``render_poses`` makes small thumbnails; ``build_library`` puts it together into a cached
``PoseLibrary`` (``addon/methods/exprgen/library.py``). Every value, scene setting, camera and
light this module touches is restored or removed afterwards, also on errors and cancel.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import bpy
import numpy as np
from mathutils import Euler, Vector
from mathutils.bvhtree import BVHTree

from ..addon.errors import InputError
from ..addon.methods.exprgen import library as lib
from ..addon.progress import Cancelled, Progress
from ..addon.retarget.character import BONE, OBJECT, PROPERTY, SHAPE_KEY, Character, Control

REGION_FRACTION = 0.002     # a vertex is in the face region if a control moves it > this × head size
MIN_PRESENCE = 0.5          # below this face presence on the render, auto_landmarks finds no face


# ----------------------------------------------------------------------------------------------
# setting control values (with undo)

class _Setter:
    """Writes control values and remembers every original value, so ``restore`` undoes all."""

    def __init__(self, controls: Sequence[Control]):
        self.controls = list(controls)
        self._saved: list[tuple[Callable[[], None]]] = []
        self._seen: set = set()
        self._writers = [self._writer(c) for c in self.controls]

    def _remember(self, ident, undo: Callable[[], None]) -> None:
        if ident not in self._seen:
            self._seen.add(ident)
            self._saved.append(undo)

    def _writer(self, c: Control) -> Callable[[float], None]:
        owner_obj = bpy.data.objects.get(c.object)
        if owner_obj is None:
            raise InputError(f"control {c.key}: object '{c.object}' not found")
        if c.kind == SHAPE_KEY:
            keys = owner_obj.data.shape_keys if owner_obj.type == "MESH" else None
            kb = keys.key_blocks.get(c.name) if keys is not None else None
            if kb is None:
                raise InputError(f"control {c.key}: shape key '{c.name}' not found")
            old_value, old_min, old_max = kb.value, kb.slider_min, kb.slider_max

            def undo(kb=kb):
                kb.slider_min, kb.slider_max = old_min, old_max
                kb.value = old_value

            def write(v, kb=kb):
                kb.value = v
            self._remember(("sk", owner_obj.name, c.name), undo)
            return write
        if c.kind == PROPERTY:
            owner = owner_obj.pose.bones[c.bone] if c.bone else owner_obj
            if c.name not in owner.keys():
                raise InputError(f"control {c.key}: custom property '{c.name}' not found")
            old = owner[c.name]
            cast = int if isinstance(old, int) else float

            def undo(owner=owner):
                owner[c.name] = old

            def write(v, owner=owner):
                owner[c.name] = cast(round(v)) if cast is int else float(v)
            self._remember(("prop", owner_obj.name, c.bone, c.name), undo)
            return write
        if c.kind in (BONE, OBJECT):
            target = owner_obj.pose.bones[c.name] if c.kind == BONE else owner_obj
            attr, _, rest = c.channel.partition("[")
            index = int(rest.rstrip("]")) if rest else 0
            mode = target.rotation_mode
            saved = {a: tuple(getattr(target, a)) for a in ("location", "rotation_euler", "rotation_quaternion",
                                                            "scale")}

            def undo(target=target):
                for a, v in saved.items():
                    setattr(target, a, v)
            self._remember((c.kind, owner_obj.name, c.name), undo)
            if attr == "rotation_euler" and mode in ("QUATERNION", "AXIS_ANGLE"):
                if mode == "AXIS_ANGLE":
                    raise InputError(f"control {c.key}: axis-angle rotation is not supported")

                def write(v, target=target):
                    # the Euler channels of a quaternion bone: compose from the last written Euler
                    e = list(target.rotation_quaternion.to_euler("XYZ"))
                    e[index] = v
                    target.rotation_quaternion = Euler(e, "XYZ").to_quaternion()
                return write

            def write(v, target=target):
                vec = getattr(target, attr)
                vec[index] = v
            return write
        raise InputError(f"control {c.key}: unsupported kind '{c.kind}'")

    def write(self, values: np.ndarray) -> None:
        for w, v in zip(self._writers, values):
            w(float(v))

    def restore(self) -> None:
        for undo in reversed(self._saved):
            undo()


def current_values(controls: Sequence[Control]) -> np.ndarray:
    """(C,) the controls' present values (shape key value, property, channel)."""
    out = np.zeros(len(controls), np.float32)
    for i, c in enumerate(controls):
        o = bpy.data.objects[c.object]
        if c.kind == SHAPE_KEY:
            out[i] = o.data.shape_keys.key_blocks[c.name].value
        elif c.kind == PROPERTY:
            out[i] = (o.pose.bones[c.bone] if c.bone else o)[c.name]
        else:
            t = o.pose.bones[c.name] if c.kind == BONE else o
            attr, _, rest = c.channel.partition("[")
            out[i] = getattr(t, attr)[int(rest.rstrip("]")) if rest else 0]
    return out


def _check_cancel(cancel, progress, stage, done, total, t0):
    if cancel is not None and cancel():
        raise Cancelled("cancelled")
    if progress is not None and progress(Progress(stage, done, total, time.perf_counter() - t0)) is False:
        raise Cancelled("cancelled")


def _iter_poses(obj, controls, values, cancel=None, progress=None, stage="evaluating poses"):
    """Yield (pose index, (V, 3) float32 object-space positions of every evaluated vertex)."""
    if obj.type != "MESH":
        raise InputError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh")
    values = np.asarray(values, np.float32).reshape(-1, len(controls))
    n = len(obj.data.vertices)
    setter = _Setter(controls)
    buf = np.empty(n * 3, np.float32)
    t0 = time.perf_counter()
    try:
        for p, row in enumerate(values):
            _check_cancel(cancel, progress, stage, p, len(values), t0)
            setter.write(row)
            depsgraph = bpy.context.evaluated_depsgraph_get()
            depsgraph.update()
            ev = obj.evaluated_get(depsgraph)
            mesh = ev.to_mesh()
            try:
                if len(mesh.vertices) != n:
                    mods = ", ".join(m.name for m in obj.modifiers if m.show_viewport) or "none"
                    raise InputError(f"'{obj.name}': the evaluated mesh has {len(mesh.vertices)} vertices, the "
                                     f"mesh {n}; disable modifiers that change topology (enabled: {mods})")
                mesh.vertices.foreach_get("co", buf)
            finally:
                ev.to_mesh_clear()
            yield p, buf.reshape(n, 3)
        _check_cancel(None, progress, stage, len(values), len(values), t0)
    finally:
        setter.restore()
        bpy.context.evaluated_depsgraph_get().update()


def drain(steps):
    """Run a ``*_steps`` generator to its end and return its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value


def evaluate_steps(obj, controls: Sequence[Control], values: np.ndarray, vertex_ids=None,
                   progress=None, cancel: Callable[[], bool] | None = None):
    """``evaluate_poses`` as a generator: yields after each pose, returns the positions; closing it
    early restores the control values."""
    values = np.asarray(values, np.float32).reshape(-1, len(controls))
    ids = None if vertex_ids is None else np.asarray(vertex_ids, np.int64)
    count = len(obj.data.vertices) if ids is None else len(ids)
    out = np.empty((len(values), count, 3), np.float32)
    poses = _iter_poses(obj, controls, values, cancel, progress)
    try:
        for p, co in poses:
            out[p] = co if ids is None else co[ids]
            yield
    finally:
        poses.close()
    return out


def evaluate_poses(obj, controls: Sequence[Control], values: np.ndarray, vertex_ids=None,
                   progress=None, cancel: Callable[[], bool] | None = None) -> np.ndarray:
    """(P, len(vertex_ids), 3) float32 object-space positions of ``vertex_ids`` (all if None) of
    mesh ``obj`` at each row of ``values`` (P, C). Control values are restored afterwards."""
    return drain(evaluate_steps(obj, controls, values, vertex_ids, progress, cancel))


def rig_digest(obj) -> str:
    """sha256 of what the controls do: every shape key's coordinates, its relative key and vertex
    group, the drivers' expressions and the modifiers' settings (a re-sculpted key, a new driver or
    a changed modifier rebuilds the pose library)."""
    import hashlib
    h = hashlib.sha256()
    keys = obj.data.shape_keys if obj.type == "MESH" else None
    if keys is not None:
        co = np.empty(len(obj.data.vertices) * 3, np.float32)
        for kb in keys.key_blocks:
            kb.data.foreach_get("co", co)
            h.update(np.round(co, 6).tobytes())
            h.update(f"{kb.relative_key.name}|{kb.vertex_group}|{kb.interpolation}".encode())
        ad = keys.animation_data
        for d in (ad.drivers if ad is not None else ()):
            h.update(f"{d.data_path}[{d.array_index}]={d.driver.type}:{d.driver.expression}".encode())
    for m in obj.modifiers:
        h.update(f"{m.type}:{m.name}:{m.show_viewport}".encode())
    from .scene_data import BONE_RANGES, deforming_armatures
    if obj.get(BONE_RANGES):
        # declared bone channels: what a bone does is its rest placement and the skin weights
        for arm in deforming_armatures(obj):
            for b in bpy.data.objects[arm].data.bones:
                h.update(f"{b.name}:{b.parent.name if b.parent else ''}".encode())
                h.update(np.round(np.array(b.matrix_local, np.float64), 6).tobytes())
        for v in obj.data.vertices:
            h.update(np.array([(g.group, round(g.weight, 6)) for g in v.groups], np.float64).tobytes())
    return h.hexdigest()


def rest_positions(obj) -> np.ndarray:
    """(V, 3) float32 positions of the mesh data (the reference shape)."""
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def head_size(points: np.ndarray) -> float:
    """Bounding-box diagonal of (V, 3) points."""
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) if len(points) else 0.0


def face_region(obj, controls: Sequence[Control], landmark_ids=(), fraction: float = REGION_FRACTION,
                values: np.ndarray | None = None, progress=None, cancel=None) -> np.ndarray:
    """Sorted int32 vertex ids that some control moves by more than ``fraction`` × head size
    (judged on ``values`` or, by default, each control alone at both ends of its range), plus the
    landmark vertices (ids < 0 ignored)."""
    return drain(face_region_steps(obj, controls, landmark_ids, fraction, values, progress, cancel))


def face_region_steps(obj, controls: Sequence[Control], landmark_ids=(), fraction: float = REGION_FRACTION,
                      values: np.ndarray | None = None, progress=None, cancel=None):
    """``face_region`` as a generator (yields after each pose, returns the ids)."""
    neutral = lib.neutral_values(controls)
    if values is None:
        rows = [neutral]
        for i, c in enumerate(controls):
            for end in (c.minimum, c.maximum):
                if abs(end - neutral[i]) > 1e-6:
                    r = neutral.copy()
                    r[i] = end
                    rows.append(r)
        values = np.array(rows, np.float32)
    values = np.asarray(values, np.float32)
    base = None
    moved = None
    poses = _iter_poses(obj, controls, np.vstack([neutral[None], values]), cancel, progress,
                        "finding the face region")
    try:
        for p, co in poses:
            if p == 0:
                base = co.copy()
                moved = np.zeros(len(co), np.float32)
            else:
                np.maximum(moved, np.sqrt(((co - base) ** 2).sum(axis=1)), out=moved)
            yield
    finally:
        poses.close()
    ids = np.nonzero(moved > fraction * head_size(base))[0]
    extra = np.asarray([i for i in landmark_ids if i >= 0], np.int64)
    return np.union1d(ids, extra).astype(np.int32)


# ----------------------------------------------------------------------------------------------
# rendering

@dataclass
class Frame:
    """An orthographic front view (looking along +Y) of a world-space box."""
    centre: Vector
    scale: float           # ortho_scale: the image's side in metres
    distance: float        # camera distance in front (-Y) of the box centre

    def to_pixel(self, world: np.ndarray, size: int) -> np.ndarray:
        """(N, 3) world points → (N, 2) pixel coordinates (x right = +X, y down = -Z)."""
        w = np.asarray(world, np.float64)
        u = ((w[:, 0] - self.centre.x) / self.scale + 0.5) * size
        v = (0.5 - (w[:, 2] - self.centre.z) / self.scale) * size
        return np.stack([u, v], axis=1)

    def ray(self, px: float, py: float, size: int) -> tuple[Vector, Vector]:
        """World-space origin and direction of the camera ray through pixel (px, py)."""
        x = self.centre.x + (px / size - 0.5) * self.scale
        z = self.centre.z + (0.5 - py / size) * self.scale
        return Vector((x, self.centre.y - self.distance, z)), Vector((0.0, 1.0, 0.0))


def front_frame(obj, margin: float = 1.1) -> Frame:
    """Auto-frame the object's world bounding box from the front."""
    corners = np.array([obj.matrix_world @ Vector(c) for c in obj.bound_box], np.float64)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    centre = Vector(((lo + hi) / 2).tolist())
    scale = float(max(hi[0] - lo[0], hi[2] - lo[2]) * margin) or 1.0
    depth = float(hi[1] - lo[1])
    return Frame(centre, scale, depth + scale * 2.0)


@contextmanager
def _stage(obj, size: int, samples: int):
    """A temporary camera, three sun lights and render settings; all removed/restored on exit."""
    scene = bpy.context.scene
    render = scene.render
    saved = []

    def setv(owner, attr, value):
        saved.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, value)

    frame = front_frame(obj)
    created_objects, created_data = [], []
    had_results = {i.name for i in bpy.data.images if i.type == "RENDER_RESULT"}
    try:
        # render only the character's own objects (its top-most parent and all under it): another
        # character standing in front of it (both at the origin) would give the other's landmarks
        root = obj
        while root.parent is not None:
            root = root.parent
        keep = {root.name, *(c.name for c in root.children_recursive)}
        for other in scene.objects:
            if other.name not in keep and not other.hide_render:
                try:
                    setv(other, "hide_render", True)
                except (AttributeError, TypeError, RuntimeError):   # linked, not editable
                    pass
        cam_data = bpy.data.cameras.new("MimicAnalysisCamera")
        created_data.append(cam_data)
        cam_data.type = "ORTHO"
        cam_data.ortho_scale = frame.scale
        cam_data.clip_start = 0.001 * frame.scale
        cam_data.clip_end = 10.0 * (frame.distance + frame.scale)
        cam = bpy.data.objects.new("MimicAnalysisCamera", cam_data)
        created_objects.append(cam)
        scene.collection.objects.link(cam)
        cam.location = frame.centre + Vector((0.0, -frame.distance, 0.0))
        cam.rotation_euler = (math.pi / 2, 0.0, 0.0)
        for name, rot, energy in (("Key", (math.radians(60), 0.0, math.radians(-25)), 3.0),
                                  ("Fill", (math.radians(75), 0.0, math.radians(40)), 1.5),
                                  ("Top", (math.radians(20), 0.0, 0.0), 1.0)):
            ld = bpy.data.lights.new(f"MimicAnalysis{name}", "SUN")
            created_data.append(ld)
            ld.energy = energy
            lo = bpy.data.objects.new(f"MimicAnalysis{name}", ld)
            created_objects.append(lo)
            scene.collection.objects.link(lo)
            lo.rotation_euler = rot
        setv(scene, "camera", cam)
        setv(render, "engine", "CYCLES")
        setv(render, "resolution_x", size)
        setv(render, "resolution_y", size)
        setv(render, "resolution_percentage", 100)
        setv(render, "pixel_aspect_x", 1.0)
        setv(render, "pixel_aspect_y", 1.0)
        setv(render, "film_transparent", False)
        setv(render, "use_border", False)
        setv(render.image_settings, "file_format", "PNG")
        setv(render.image_settings, "color_mode", "RGB")
        setv(render.image_settings, "color_depth", "8")
        cy = scene.cycles
        setv(cy, "device", "CPU")
        setv(cy, "samples", samples)
        setv(cy, "use_adaptive_sampling", False)
        setv(cy, "use_denoising", False)
        if hasattr(cy, "time_limit"):
            setv(cy, "time_limit", 0.0)
        setv(render, "filepath", render.filepath)
        yield frame
    finally:
        for owner, attr, value in reversed(saved):
            try:
                setattr(owner, attr, value)
            except (AttributeError, TypeError, ReferenceError):
                pass
        for o in created_objects:
            bpy.data.objects.remove(o, do_unlink=True)
        for d in created_data:
            (bpy.data.cameras if isinstance(d, bpy.types.Camera) else bpy.data.lights).remove(d)
        for img in [i for i in bpy.data.images if i.type == "RENDER_RESULT" and i.name not in had_results]:
            bpy.data.images.remove(img)   # the "Render Result" our render created


def _render_to_array(path: str) -> np.ndarray:
    """Render the scene's camera to ``path`` and return it as (H, W, 3) uint8 BGR."""
    import cv2
    bpy.context.scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"the render could not be read back from {path}")
    return img


def render_poses(obj, controls: Sequence[Control], values: np.ndarray, indices: Sequence[int],
                 size: int = 128, samples: int = 8, cancel=None, progress=None) -> np.ndarray:
    """(len(indices), size, size, 3) uint8 RGB renders of ``values[indices]`` (front, auto-framed)."""
    return drain(render_steps(obj, controls, values, indices, size, samples, cancel, progress))


def render_steps(obj, controls: Sequence[Control], values: np.ndarray, indices: Sequence[int],
                 size: int = 128, samples: int = 8, cancel=None, progress=None):
    """``render_poses`` as a generator (yields after each render; closing it early restores the
    scene and the control values)."""
    values = np.asarray(values, np.float32).reshape(-1, len(controls))
    out = np.zeros((len(indices), size, size, 3), np.uint8)
    setter = _Setter(controls)
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="mimic-render-") as tmp, _stage(obj, size, samples):
            for k, p in enumerate(indices):
                _check_cancel(cancel, progress, "rendering poses", k, len(indices), t0)
                setter.write(values[int(p)])
                img = _render_to_array(os.path.join(tmp, f"pose{k}.png"))
                out[k] = img[:, :, ::-1]
                yield
    finally:
        setter.restore()
    return out


# ----------------------------------------------------------------------------------------------
# landmarks from a render

@dataclass
class AutoLandmarks:
    """Result of ``auto_landmarks``."""
    vertices: dict[str, int]               # name → vertex index (names with no hit left out)
    confidence: dict[str, float]           # name → [0, 1] (presence × hit × agreement)
    presence: float                        # landmark-model face presence on the render
    points: np.ndarray                     # (478, 3) landmarks in render pixels
    image: np.ndarray | None = None        # (S, S, 3) uint8 RGB render
    warnings: list[str] = field(default_factory=list)

    def ids(self) -> np.ndarray:
        return lib.landmark_array(self.vertices)

    def confidences(self) -> np.ndarray:
        return np.array([self.confidence.get(n, 0.0) for n in lib.LANDMARK_NAMES], np.float32)


def find_face(image: np.ndarray):
    """(478, 3) landmarks and presence of the best face on a BGR ``image``: BlazeFace detections
    (short and full range) and centred crops as starting ROIs, each refined twice from its own
    landmarks (as the tracker does)."""
    from ..addon.tracking import roi as roi_mod
    from ..addon.tracking.detection import FULL_RANGE, SHORT_RANGE, FaceDetector
    from ..addon.tracking.landmarker import FaceLandmarker

    h, w = image.shape[:2]
    starts = []
    for spec in (SHORT_RANGE, FULL_RANGE):
        try:
            for det in FaceDetector(spec, min_score=0.3)(image):
                starts.append(roi_mod.from_detection(det.box, det.keypoints))
        except Exception:   # noqa: BLE001 - a missing detector model leaves the centred crops
            pass
    for frac in (0.6, 0.8, 1.0):
        starts.append(roi_mod.Roi(w / 2, h / 2, frac * max(w, h), 0.0))
    marker = FaceLandmarker()
    best = (None, -1.0)
    for start in starts:
        res = marker(image, start)
        for _ in range(2):
            if res.presence < 0.1:
                break
            nxt = marker(image, roi_mod.from_landmarks(res.landmarks))
            if nxt.presence < res.presence * 0.9:
                break
            res = nxt
        if res.presence > best[1]:
            best = (res.landmarks, res.presence)
    return best


def _triangles(obj) -> np.ndarray:
    mesh = obj.data
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3)


def _islands(count: int, tris: np.ndarray) -> np.ndarray:
    """(V,) connected-component label of each vertex (the smallest vertex id of its island)."""
    labels = np.arange(count)
    if len(tris) == 0:
        return labels
    while True:
        before = labels.copy()
        m = labels[tris].min(axis=1)
        for k in range(3):
            np.minimum.at(labels, tris[:, k], m)
        while True:   # pointer jumping
            jumped = labels[labels]
            if np.array_equal(jumped, labels):
                break
            labels = jumped
        if np.array_equal(labels, before):
            return labels


def auto_landmarks(obj, size: int = 448, samples: int = 16, controls: Sequence[Control] | None = None,
                   min_presence: float = MIN_PRESENCE, keep_image: bool = False) -> AutoLandmarks:
    """Find the 20 named landmark vertices of mesh ``obj`` by rendering its neutral pose from the
    front (Cycles CPU, orthographic, auto-framed), running Mimic's landmark model on the render and
    casting each point's camera ray onto the mesh (nearest vertex of the hit triangle).

    ``controls`` (default: all of ``describe(obj)``'s shape keys and properties) are set to neutral
    for the render and restored. Raises ``InputError`` when no face (presence < ``min_presence``)
    is found on the render.
    """
    if obj.type != "MESH":
        raise InputError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh")
    if controls is None:
        from .scene_data import describe
        try:
            controls = expression_controls(describe(obj))
        except InputError:
            controls = []
    controls = list(controls)
    neutral = lib.neutral_values(controls)
    # neutral positions (object space) with the original topology, for the ray casts
    co = evaluate_poses(obj, controls, neutral[None])[0] if controls else \
        next(_iter_poses(obj, [], np.zeros((1, 0))))[1].copy()
    setter = _Setter(controls)
    try:
        setter.write(neutral)
        with tempfile.TemporaryDirectory(prefix="mimic-landmarks-") as tmp, _stage(obj, size, samples) as frame:
            image = _render_to_array(os.path.join(tmp, "front.png"))
    finally:
        setter.restore()
    points, presence = find_face(image)
    notes = []
    if points is None or presence < min_presence:
        raise InputError(f"no face found on a front render of '{obj.name}' (face presence {max(presence, 0):.2f} "
                         f"< {min_presence}); give the landmark vertices in a landmark file instead")
    if presence < 0.8:
        notes.append(f"weak face presence {presence:.2f} on the render of '{obj.name}': check the landmarks")
    tris = _triangles(obj)
    bvh = BVHTree.FromPolygons(co.tolist(), tris.tolist(), all_triangles=True)
    inv = obj.matrix_world.inverted()
    inv3 = inv.to_3x3()
    world = np.asarray(obj.matrix_world, np.float64)
    eye = np.linalg.norm(points[263, :2] - points[33, :2]) or size * 0.2
    wco = co @ world[:3, :3].T + world[:3, 3]
    pix = frame.to_pixel(wco, size)
    hits = {}
    for name in lib.LANDMARK_NAMES:
        px, py = points[lib.MEDIAPIPE_INDEX[name], :2]
        origin, direction = frame.ray(float(px), float(py), size)
        loc, _normal, tri, _dist = bvh.ray_cast(inv @ origin, (inv3 @ direction).normalized())
        if loc is None:
            hits[name] = (None, 0.5)
        else:
            cand = tris[tri]
            d = np.linalg.norm(co[cand] - np.array(loc), axis=1)
            hits[name] = (int(cand[int(np.argmin(d))]), 1.0)
    # the face's skin: the mesh island most rays hit (eyeballs, teeth, gums are other islands)
    labels = _islands(len(co), tris)
    hit_labels = [labels[v] for v, _ in hits.values() if v is not None]
    skin = int(np.bincount(hit_labels).argmax()) if hit_labels else -1
    on_skin = labels == skin if skin >= 0 else np.ones(len(co), bool)
    # landmarks lie on the front half (toward the camera) of the character
    front_half = wco[:, 1] < frame.centre.y
    skin_ids = np.nonzero(on_skin & front_half)[0]
    if len(skin_ids) == 0:
        skin_ids = np.nonzero(front_half)[0]
    radius = 0.05 * eye
    depth_tol = 0.06 * frame.scale   # deeper than this behind the skin in front: through a gap

    def nearest_front(px, py) -> int:
        d2 = np.linalg.norm(pix[skin_ids] - [px, py], axis=1)
        near = skin_ids[d2 <= max(d2.min() * 1.5, radius)]
        return int(near[np.argmin(wco[near, 1])])

    def front(px, py) -> float:
        return float(wco[nearest_front(px, py), 1])

    vertices, confidence = {}, {}
    for name in lib.LANDMARK_NAMES:
        px, py = points[lib.MEDIAPIPE_INDEX[name], :2]
        v, hit = hits[name]
        if v is None or labels[v] != skin or not front_half[v] or wco[v, 1] > front(px, py) + depth_tol:
            # the ray misses (a point beyond the silhouette, e.g. a chin under a snout), or passes
            # the skin (between the lips, onto an eyeball): the frontmost skin vertex projecting
            # nearest to the point instead, at reduced confidence
            why = "misses the mesh" if v is None else "hits another surface"
            v, hit = nearest_front(px, py), (0.5 if v is None else 0.75)
            notes.append(f"landmark {name}: its camera ray {why}; took the nearest front skin vertex")
        err = float(np.linalg.norm(pix[v] - [px, py]))
        agreement = math.exp(-(err / (0.1 * eye)) ** 2)
        vertices[name] = v
        confidence[name] = float(np.clip(presence * hit * agreement, 0.0, 1.0))
    # a closed mouth / eye: both points of a pair on one seam vertex → the nearest skin vertex
    # above it for the upper point and below it for the lower one
    for up, down in (("lip_upper", "lip_lower"), ("eyelid_upper_left", "eyelid_lower_left"),
                     ("eyelid_upper_right", "eyelid_lower_right")):
        if up in vertices and vertices.get(up) == vertices.get(down):
            v0 = vertices[up]
            eps = 1e-4 * frame.scale
            for name, sign in ((up, 1.0), (down, -1.0)):
                side = skin_ids[sign * (wco[skin_ids, 2] - wco[v0, 2]) > eps]
                if len(side):
                    d2 = np.linalg.norm(pix[side] - pix[v0], axis=1) + 0.5 * np.maximum(
                        wco[side, 1] - wco[v0, 1], 0) / frame.scale * size
                    vertices[name] = int(side[np.argmin(d2)])
    for n in notes:
        warnings.warn(n)
    return AutoLandmarks(vertices, confidence, float(presence), points,
                         image[:, :, ::-1].copy() if keep_image else None, notes)


# ----------------------------------------------------------------------------------------------
# the library

def default_cache_dir() -> Path:
    """Mimic's cache folder in Blender's user resources (the extension's user folder if installed
    as an extension, else ``<user datafiles>/mimic/cache``)."""
    root = __package__.rsplit(".", 1)[0]
    try:
        return Path(bpy.utils.extension_path_user(root, path="cache", create=True))
    except (ValueError, AttributeError, KeyError, RuntimeError):
        return Path(bpy.utils.user_resource("DATAFILES", path=os.path.join("mimic", "cache"), create=True))


def expression_controls(character: Character) -> list[Control]:
    """The controls a pose library samples: shape keys, custom properties and the bone channels
    declared with a range (``scene_data.set_bone_ranges``); not head / eye pose."""
    declared = set(character.declared_bones)
    return [c for c in character.controls if c.kind in (SHAPE_KEY, PROPERTY) or c.key in declared]


def _thumbnail_indices(values: np.ndarray, count: int) -> np.ndarray:
    if count <= 0:
        return np.zeros(0, np.int32)
    singles = lib.single_control_rows(values)
    picks = [0] + [rows[-1] for _, rows in sorted(singles.items())]   # neutral + each control at full
    if len(picks) < count:
        rest = [p for p in range(len(values)) if p not in set(picks)]
        picks += rest[:count - len(picks)]
    return np.array(picks[:count], np.int32)


def build_library(obj, character: Character, cache_dir: str | Path | None = None,
                  landmarks: dict | str | Path | None = None, n_random: int = 64, renders: int = 0,
                  seed: int = 0, pairs: Sequence[tuple[int, int]] | None = None,
                  controls: Sequence[Control] | None = None, render_size: int = 96,
                  progress=None, cancel=None) -> lib.PoseLibrary:
    """The ``PoseLibrary`` of mesh ``obj`` for ``character`` (its shape-key and property controls
    unless ``controls`` is given): loaded from ``cache_dir`` (default ``default_cache_dir()``)
    when a library with the same character hash is there, otherwise built and saved atomically.

    ``landmarks``: {name: vertex} or a landmark file path; None finds them with ``auto_landmarks``
    (when that finds no face the library is built without landmarks, noted in its metadata).
    ``renders``: how many thumbnails to render (neutral first, then each control at full). They are
    not part of the cache key: a cached library with fewer thumbnails gets them added (and saved),
    one with at least as many is returned as it is.
    """
    return drain(library_steps(obj, character, cache_dir, landmarks, n_random, renders, seed, pairs, controls,
                               render_size, progress, cancel))


def library_path(obj, character: Character, cache_dir: str | Path | None = None,
                 landmarks: dict | str | Path | None = None, n_random: int = 64, seed: int = 0,
                 pairs: Sequence[tuple[int, int]] | None = None,
                 controls: Sequence[Control] | None = None) -> Path:
    """Where ``build_library`` with these arguments keeps its library (whether or not it exists yet)."""
    return _library_key(obj, character, cache_dir, landmarks, n_random, seed, pairs, controls)[0]


def _library_key(obj, character, cache_dir, landmarks, n_random, seed, pairs, controls):
    controls = list(expression_controls(character) if controls is None else controls)
    if not controls:
        raise InputError(f"'{obj.name}' has no shape keys or custom properties to build a pose library from")
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    nverts = len(obj.data.vertices)
    given = None
    if isinstance(landmarks, (str, Path)):
        given = lib.load_landmarks(landmarks, nverts)
    elif landmarks is not None:
        given = lib.validate_landmarks(dict(landmarks), nverts)
    extra = f"n_random={n_random};seed={seed};pairs={list(pairs or [])};" \
            f"landmarks={sorted(given.items()) if given is not None else 'auto; ' + lib.AUTO_CHECKS}"
    h = lib.character_hash(rest_positions(obj), len(obj.data.polygons), controls, extra + ";" + rig_digest(obj))
    return lib.cache_path(cache_dir, obj.name, h), h, controls, given


def _thumbnail_count(library: lib.PoseLibrary, size: int) -> int:
    t = library.thumbnails
    return 0 if t is None or t.ndim != 4 or t.shape[1] != size else int(len(t))


def library_steps(obj, character: Character, cache_dir: str | Path | None = None,
                  landmarks: dict | str | Path | None = None, n_random: int = 64, renders: int = 0,
                  seed: int = 0, pairs: Sequence[tuple[int, int]] | None = None,
                  controls: Sequence[Control] | None = None, render_size: int = 96,
                  progress=None, cancel=None):
    """``build_library`` as a generator: yields after each evaluated pose, render and stage, returns
    the ``PoseLibrary`` (``StopIteration.value``; ``drain`` runs it). Closing it early (a modal
    operator's Esc) restores every control value and scene setting and writes no file."""
    if obj.type != "MESH":
        raise InputError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh")
    path, h, controls, given = _library_key(obj, character, cache_dir, landmarks, n_random, seed, pairs, controls)
    nverts = len(obj.data.vertices)
    if path.exists():
        try:
            cached = lib.PoseLibrary.load(path)
        except InputError:
            cached = None
        if cached is not None and cached.character_hash == h:
            if renders <= _thumbnail_count(cached, render_size):
                return cached
            thumb_idx = _thumbnail_indices(cached.values, renders)
            lib.check_writable(path, "the pose library")
            cached.thumbnails = yield from render_steps(obj, controls, cached.values, thumb_idx, size=render_size,
                                                        cancel=cancel, progress=progress)
            cached.thumbnail_poses = thumb_idx
            cached.save(path)
            return cached
    lib.check_writable(path, "the pose library")      # before the build, not after it
    t0 = time.perf_counter()
    notes = []
    if given is not None:
        ids = lib.landmark_array(given)
        conf = np.where(ids >= 0, 1.0, 0.0).astype(np.float32)
    else:
        _check_cancel(cancel, progress, "finding landmarks", 0, 1, t0)
        yield
        try:
            found = auto_landmarks(obj, controls=controls)
            ids, conf = found.ids(), found.confidences()
            notes += found.warnings
        except InputError as exc:
            notes.append(str(exc))
            ids = np.full(len(lib.LANDMARK_NAMES), -1, np.int32)
            conf = np.zeros(len(lib.LANDMARK_NAMES), np.float32)
        yield
    values = lib.sample_poses(controls, n_random, seed, pairs=pairs)
    region = yield from face_region_steps(obj, controls, ids, cancel=cancel, progress=progress)
    pos = yield from evaluate_steps(obj, controls, values, region, progress=progress, cancel=cancel)
    if given is None:                       # automatic points: the lower lip checked by what the controls do
        ids, note = lib.moving_lower_lip(ids, region, pos, values)
        if note:
            notes.append(note)
            conf[lib.LANDMARK_NAMES.index("lip_lower")] = min(conf[lib.LANDMARK_NAMES.index("lip_lower")], 0.5)
        ids, brow_notes = lib.check_brows(ids, region, pos, values)     # and the brows (not on the eyelid)
        for note in brow_notes:
            notes.append(note)
            j = lib.LANDMARK_NAMES.index(note.split(":", 1)[0])
            conf[j] = min(conf[j], 0.5)
    column = {int(v): k for k, v in enumerate(region)}
    lm = np.full((len(values), len(lib.LANDMARK_NAMES), 3), np.nan, np.float32)
    for j, v in enumerate(ids):
        if v >= 0:
            lm[:, j] = pos[:, column[int(v)]]
    thumbs = thumb_idx = None
    if renders > 0:
        thumb_idx = _thumbnail_indices(values, renders)
        thumbs = yield from render_steps(obj, controls, values, thumb_idx, size=render_size, cancel=cancel,
                                         progress=progress)
    library = lib.PoseLibrary(
        keys=[c.key for c in controls], values=values, landmarks=lm, region=pos.astype(np.float16),
        region_ids=region, neutral=pos[0], landmark_ids=ids, landmark_confidence=conf,
        thumbnails=thumbs, thumbnail_poses=thumb_idx,
        metadata=lib.new_metadata(h, object=obj.name, vertex_count=nverts, n_random=n_random, seed=seed,
                                  build_seconds=round(time.perf_counter() - t0, 3), notes=notes,
                                  ranges=[[float(c.minimum), float(c.maximum)] for c in controls]))
    if cancel is not None and cancel():
        raise Cancelled("cancelled")
    library.save(path)
    return library

