"""Cycles (CPU) renders of random ICT faces, and the landmark model's reading of each render.

    python training/render_ict.py --split train --count 300 --size 256
    python training/render_ict.py --split val            # 8 sequences x 40 frames (held out)
    python training/render_ict.py --split seqdev         # 20 more sequences, drawn like val: for tuning
    python training/render_ict.py --split neutral --count 24
    python training/render_ict.py --split grey --count 8  # untextured grey neutral faces

Each sample ``i`` of a split is drawn from ``numpy.random.default_rng([seed, split code, i])``
(val, seqdev: one generator per sequence), so any chunk can be (re)rendered alone and the result does
not depend on the order. Samples are cached as ``.cache/ict_renders/<split>/<i:05d>.png`` and
``<i:05d>.npz`` (parameters, appearance, render time; then ``obs_*``: the tracker's reading);
existing files are skipped (resumable; ``--start``/``--count`` select a chunk). ``--collect``
stacks a split into ``.cache/ict_renders/<split>.npz`` (see docs/dataset-ict.md).

Observation runs the project's tracker (BlazeFace -> ROI -> 478 landmarks -> second ROI from
the landmarks -> MediaPipe blendshapes), each train/neutral/grey image on its own (a shot cut
before each), each val / seqdev sequence in order as a video.

The face model has no texture: skin albedo, brows, lips, lash line, scalp hair and irises are
painted by the shader from per-vertex fields computed on the neutral mesh (distance to the brow
line, signed distance to the lip and eye contours, radius from the eye axis, height above a
hairline). The see-through eye layers (lacrimal fluid, eye blend, eye occlusion) and the
eyelash cards are not rendered.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from training import ict_params as P  # noqa: E402
from training.ict_model import EyeRig, ICTModel, eyeball_centre  # noqa: E402

CACHE = ROOT / ".cache" / "ict_renders"
SPLITS = {"train": 1, "val": 2, "neutral": 3, "grey": 4, "seqdev": 5}
SEQUENCE_SPLITS = ("val", "seqdev")     # sequences of VAL_FRAMES frames, tracked as videos
VAL_SEQUENCES, VAL_FRAMES = 8, 40
SEQDEV_SEQUENCES = 20
LASH_PARTS = ("Eyelashes left", "Eyelashes right")
HIDDEN_PARTS = ("Lacrimal fluid left", "Lacrimal fluid right", "Eye blend left", "Eye blend right",
                "Eye occlusion left", "Eye occlusion right") + LASH_PARTS


# -- parameters --------------------------------------------------------------------------------
SKIN_LIGHT = np.array([0.80, 0.56, 0.43])   # linear RGB albedo
SKIN_DARK = np.array([0.09, 0.045, 0.025])
HAIR = {"black": (0.012, 0.009, 0.007), "dark brown": (0.03, 0.017, 0.009), "brown": (0.08, 0.04, 0.018),
        "blonde": (0.35, 0.23, 0.10), "red": (0.22, 0.07, 0.025), "grey": (0.30, 0.29, 0.28)}
HAIR_P = np.array([0.25, 0.3, 0.2, 0.1, 0.05, 0.1])
IRIS = {"dark brown": (0.03, 0.014, 0.006), "brown": (0.09, 0.04, 0.012), "hazel": (0.14, 0.10, 0.03),
        "green": (0.08, 0.13, 0.05), "blue": (0.10, 0.18, 0.32), "grey": (0.16, 0.18, 0.20)}
IRIS_P = np.array([0.35, 0.25, 0.1, 0.08, 0.15, 0.07])


def sample_appearance(rng: np.random.Generator, grey: bool = False) -> dict:
    """Albedo, painting and lighting parameters of one render (floats / float arrays only)."""
    tone = rng.uniform(0, 1)
    skin = np.exp(np.log(SKIN_LIGHT) * (1 - tone) + np.log(SKIN_DARK) * tone) * rng.uniform(0.9, 1.1, 3)
    # darker skin: mostly black / dark brown hair and brown irises
    dark = np.clip((tone - 0.4) / 0.4, 0, 1)
    hp = HAIR_P * np.array([1 + 3 * dark, 1 + 2 * dark, 1, 1 - dark, 1 - dark, 1 - 0.5 * dark])
    ip = IRIS_P * np.array([1 + 4 * dark, 1 + 2 * dark, 1, 1 - dark, 1 - dark, 1 - dark])
    hair = np.array(list(HAIR.values())[rng.choice(len(HAIR), p=hp / hp.sum())]) * rng.uniform(0.7, 1.3)
    iris = np.array(list(IRIS.values())[rng.choice(len(IRIS), p=ip / ip.sum())]) * rng.uniform(0.7, 1.3)
    lip = skin * np.array([1.0, 0.55, 0.58]) * rng.uniform(0.55, 0.9)
    if rng.random() < 0.1:   # lipstick
        lip = np.array([0.35, 0.02, 0.04]) * rng.uniform(0.4, 1.2)
    az, el = np.radians(rng.uniform(-70, 70)), np.radians(rng.uniform(-15, 60))
    key = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    az2, el2 = -az + np.radians(rng.uniform(-30, 30)), np.radians(rng.uniform(-10, 40))
    fill = np.array([np.sin(az2) * np.cos(el2), np.sin(el2), np.cos(az2) * np.cos(el2)])
    bg_hsv = np.array([rng.uniform(0, 1), rng.uniform(0, 0.6), rng.uniform(0.03, 0.8)])
    app = {
        "grey": float(grey), "skin": skin, "hair": hair, "iris": iris, "lip": lip,
        "sclera": np.array([0.75, 0.68, 0.62]) * rng.uniform(0.75, 1.0),
        "brow_width": rng.uniform(0.8, 1.3), "brow_density": rng.uniform(0.55, 1.0),
        # vertical brow position (cm from the ICT 68-point brow line): centred where MediaPipe's
        # canonical face has its brows (0.245 inter-ocular distances above the eye line)
        "brow_offset": rng.uniform(-0.85, -0.35),
        "lash_width": rng.uniform(0.05, 0.13), "lash_density": rng.uniform(0.4, 0.95),
        "hairline": rng.uniform(-1.5, 1.5) if rng.random() < 0.75 else 99.0,   # 99: bald
        "pupil": rng.uniform(0.14, 0.28), "iris_radius": rng.uniform(0.56, 0.64),
        "skin_variation": rng.uniform(0.05, 0.25), "roughness": rng.uniform(0.35, 0.65),
        "key_dir": key, "key_strength": rng.uniform(1.5, 4.0), "key_angle": rng.uniform(2, 35),
        "fill_dir": fill, "fill_strength": rng.uniform(0.0, 1.2),
        "ambient": rng.uniform(0.15, 0.7), "ambient_tint": rng.uniform(0.85, 1.15, 3),
        "background": bg_hsv, "bg_noise": rng.uniform(0, 0.6), "bg_scale": rng.uniform(0.5, 4.0),
        "exposure": rng.uniform(-0.4, 0.4), "bg_seed": rng.uniform(0, 100),
    }
    if grey:
        for k in ("skin", "hair", "lip", "iris", "sclera"):
            app[k] = np.full(3, 0.5)
        app.update(brow_density=0.0, lash_density=0.0, hairline=99.0, skin_variation=0.0, pupil=0.0,
                   bg_noise=0.0, background=np.array([0.0, 0.0, 0.25]))
    return {k: np.asarray(v, np.float64) for k, v in app.items()}


def sample(split: str, index: int, seed: int, size: int) -> tuple[dict, dict]:
    """(frame parameters, appearance) of sample ``index`` of ``split`` (deterministic)."""
    code = SPLITS[split]
    if split in SEQUENCE_SPLITS:
        seq, k = divmod(index, VAL_FRAMES)
        rng = np.random.default_rng([seed, code, seq])
        frames = P.sample_sequence(rng, VAL_FRAMES, size)
        frame, app = frames[k], sample_appearance(rng)
        frame["sequence"], frame["sequence_frame"] = seq, k
        return frame, app
    rng = np.random.default_rng([seed, code, index])
    if split == "train":
        return P.sample_frame(rng, size), sample_appearance(rng)
    if split == "neutral":
        return P.sample_frame(rng, size, neutral=True), sample_appearance(rng)
    # grey: the mean identity, neutral, near-frontal (sample 0 exactly frontal)
    frame = P.sample_frame(rng, size, neutral=True)
    frame["identity"] = np.zeros_like(frame["identity"])
    frame["rotation"] = np.zeros(3) if index == 0 else frame["rotation"] * 0.5
    depth = -(frame["translation"][2] + P.FACE_CENTRE[2])
    frame["translation"] = np.array([0.0, 0.0, -depth]) - P.euler_to_rotation(*frame["rotation"]) @ P.FACE_CENTRE
    return frame, sample_appearance(rng, grey=True)


# -- painting fields (per vertex, from the neutral mesh) -----------------------------------------
def _polyline_distance(p: np.ndarray, line: np.ndarray):
    """For points (N, 3) and a polyline (M, 3): distance, nearest point (N, 3), arc-length fraction
    (0..1) of the nearest point, and that fraction extended beyond the ends (< 0 before the first
    point, > 1 after the last, measured along the end segments)."""
    seg = np.diff(line, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0], np.cumsum(seg_len)])
    best = np.full(len(p), np.inf)
    near = np.zeros_like(p)
    frac = np.zeros(len(p))
    for i in range(len(seg)):
        t = np.clip(((p - line[i]) @ seg[i]) / (seg[i] @ seg[i]), 0, 1)
        q = line[i] + t[:, None] * seg[i]
        d = np.linalg.norm(p - q, axis=1)
        closer = d < best
        best[closer], near[closer] = d[closer], q[closer]
        frac[closer] = (cum[i] + t[closer] * seg_len[i]) / cum[-1]
    ext = frac.copy()
    t0 = ((p - line[0]) @ seg[0]) / (seg[0] @ seg[0])
    t1 = ((p - line[-2]) @ seg[-1]) / (seg[-1] @ seg[-1])
    ext = np.where(frac <= 0, np.minimum(t0, 0) * seg_len[0] / cum[-1], ext)
    ext = np.where(frac >= 1, 1 + np.maximum(t1 - 1, 0) * seg_len[-1] / cum[-1], ext)
    return best, near, frac, ext


def _polygon_signed_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed 2D distance (negative inside) of points (N, 2) to a closed polygon (M, 2)."""
    closed = np.vstack([poly, poly[:1]])
    d = np.full(len(p), np.inf)
    inside = np.zeros(len(p), bool)
    for a, b in zip(closed[:-1], closed[1:]):
        t = np.clip(((p - a) @ (b - a)) / max((b - a) @ (b - a), 1e-12), 0, 1)
        d = np.minimum(d, np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1))
        crosses = ((a[1] > p[:, 1]) != (b[1] > p[:, 1]))
        x_at = a[0] + (p[:, 1] - a[1]) * (b[0] - a[0]) / np.where(b[1] != a[1], b[1] - a[1], 1e-12)
        inside ^= crosses & (p[:, 0] < x_at)
    return np.where(inside, -d, d)


def paint_fields(model: ICTModel) -> dict[str, np.ndarray]:
    """Per-vertex scalar fields for the shader (all (V,) float32; large values = far/outside)."""
    n = model.neutral.astype(np.float64)
    lm = n[model.landmarks68]
    big = np.full(len(n), 50.0)
    skin = np.zeros(len(n), bool)
    for part in ("Face", "Head and Neck"):
        skin[model.part(part)] = True
    # brows: signed distance (cm, + above) from the 68-point brow line, the half-width profile along
    # it (thick at the head, thin at the tail) and a penalty beyond its ends; the shader shifts the
    # brow vertically per sample (``brow_offset``) and thresholds |v - offset| / width
    brow_v, brow_w, brow_end = big.copy(), np.full(len(n), 0.3), big.copy()
    best = np.full(len(n), np.inf)
    zone = skin & (n[:, 2] > 4.0)
    for ids in (np.arange(17, 22), np.arange(26, 21, -1)):   # outer -> inner, per side
        line = lm[ids]
        d, q, frac, t_ext = _polyline_distance(n, line)
        nearer = zone & (d < best)
        best[nearer] = d[nearer]
        brow_v[nearer] = np.sign(n[nearer, 1] - q[nearer, 1]) * d[nearer]
        brow_w[nearer] = 0.28 + 0.22 * frac[nearer]
        brow_end[nearer] = 10.0 * (np.maximum(-t_ext[nearer], 0) + np.maximum(t_ext[nearer] - 1, 0))
    # lips: signed distance (cm) to the outer lip contour, frontal projection
    lip = big.copy()
    front = skin & (n[:, 2] > 8.5) & (n[:, 1] < -1.5) & (n[:, 1] > -5.5)
    lip[front] = _polygon_signed_distance(n[front, :2], lm[48:60, :2])
    # lash line: |signed distance| to the eye contours (upper lid darker: encoded as a smaller value)
    lash = big.copy()
    for ids in (np.arange(36, 42), np.arange(42, 48)):
        near = skin & (n[:, 2] > 6.5) & (np.abs(n[:, 1] - lm[ids, 1].mean()) < 2.0) & \
            (np.abs(n[:, 0] - lm[ids, 0].mean()) < 3.0)
        sd = _polygon_signed_distance(n[near, :2], lm[ids, :2])
        upper = n[near, 1] > lm[ids, 1].mean()
        val = np.where(sd < 0, 0.0, sd) * np.where(upper, 1.0, 2.0)
        lash[near] = np.minimum(lash[near], val)
    # scalp hair: height above a hairline that drops towards the temples and the back of the head
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    hairline = 11.3 - 4.0 * np.clip(np.abs(x) / 7.5, 0, 1) ** 2 - 7.5 * np.clip((5.0 - z) / 9.0, 0, 1)
    hair = np.where(skin, y - hairline, -50.0)
    hair[(np.abs(x) > 6.0) & (z > -1.0) & (z < 4.0) & (y < 4.5)] = -50.0     # keep the ears bare
    # eyes: radius from the eyeball axis on the front half, else far
    eye = big.copy()
    for name in ("Eyeball left", "Eyeball right"):
        ids = model.part(name)
        sclera = model.part(name.replace("Eyeball", "Sclera"))
        c, _ = eyeball_centre(n, sclera)
        q = n[ids] - c
        r = np.hypot(q[:, 0], q[:, 1])
        eye[ids] = np.where(q[:, 2] > 0, r, 5.0)
    return {k: v.astype(np.float32) for k, v in
            {"brow_v": brow_v, "brow_w": brow_w, "brow_end": brow_end, "lip": lip, "lash": lash, "hair": hair,
             "eye": eye}.items()}


# -- the Blender scene ---------------------------------------------------------------------------
class Scene:
    """One bpy scene holding the ICT mesh, its materials, two sun lights, a camera and a world."""

    def __init__(self, model: ICTModel, size: int, samples: int = 16, threads: int = 2, lashes: float = 0.0):
        """``lashes``: opacity of ICT's eyelash cards (dark; 0 = not rendered, as in the committed
        datasets; an experiment option: see docs/dataset-ict.md)."""
        import bpy  # noqa: PLC0415

        self.bpy = bpy
        self.model = model
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        self.scene = sc
        sc.render.engine = "CYCLES"
        sc.cycles.device = "CPU"
        sc.cycles.samples = samples
        sc.cycles.use_adaptive_sampling = False
        sc.cycles.use_denoising = False
        sc.cycles.max_bounces = 3
        sc.cycles.diffuse_bounces = 2
        sc.cycles.glossy_bounces = 1
        sc.cycles.transmission_bounces = 0
        sc.cycles.transparent_max_bounces = 0
        sc.cycles.caustics_reflective = False
        sc.cycles.caustics_refractive = False
        sc.cycles.seed = 0
        sc.render.threads_mode = "FIXED"
        sc.render.threads = threads
        sc.render.resolution_x = sc.render.resolution_y = size
        sc.render.resolution_percentage = 100
        sc.render.image_settings.file_format = "PNG"
        sc.render.image_settings.color_mode = "RGB"
        sc.view_settings.view_transform = "Standard"
        sc.render.use_persistent_data = True
        self.size = size

        # mesh (all vertices; the hidden see-through layers get no faces)
        self.lashes = float(lashes)
        hidden = np.zeros(model.n_vertices, bool)
        for part in HIDDEN_PARTS:
            if not (self.lashes > 0 and part in LASH_PARTS):
                hidden[model.part(part)] = True
        faces, mats = [], []
        part_material = self._part_materials()
        for f in range(len(model.face_sizes)):
            s = model.face_start[f]
            idx = model.face_indices[s:s + model.face_sizes[f]]
            if hidden[idx].any():
                continue
            faces.append(idx.tolist())
            mats.append(part_material[idx[0]])
        mesh = bpy.data.meshes.new("ict")
        mesh.from_pydata(model.neutral.tolist(), [], faces)
        mesh.polygons.foreach_set("material_index", np.array(mats, np.int32))
        mesh.polygons.foreach_set("use_smooth", np.ones(len(faces), bool))
        for name, values in paint_fields(model).items():
            a = mesh.attributes.new(name, "FLOAT", "POINT")
            a.data.foreach_set("value", values)
        rest = mesh.attributes.new("rest", "FLOAT_VECTOR", "POINT")
        rest.data.foreach_set("vector", model.neutral.ravel())
        self.mesh = mesh
        self.obj = bpy.data.objects.new("ict", mesh)
        sc.collection.objects.link(self.obj)
        self.nodes: dict[str, object] = {}
        for name in ("skin", "mouth", "gums", "teeth", "eye", "lash"):
            mesh.materials.append(getattr(self, f"_material_{name}")())

        cam = bpy.data.cameras.new("cam")
        cam.sensor_fit = "HORIZONTAL"
        cam.sensor_width = 36.0
        cam.clip_start, cam.clip_end = 1.0, 10000.0
        self.cam = bpy.data.objects.new("cam", cam)
        sc.collection.objects.link(self.cam)
        sc.camera = self.cam
        self.suns = []
        for name in ("key", "fill"):
            light = bpy.data.lights.new(name, "SUN")
            ob = bpy.data.objects.new(name, light)
            sc.collection.objects.link(ob)
            self.suns.append(ob)
        self._world()

    # materials ---------------------------------------------------------------------------------
    def _part_materials(self) -> np.ndarray:
        m = self.model
        out = np.zeros(m.n_vertices, np.int32)          # 0 skin
        out[m.part("Mouth socket")] = 1
        out[m.part("Gums and tongue")] = 2
        out[m.part("Teeth")] = 3
        out[m.part("Eyeball left")] = 4
        out[m.part("Eyeball right")] = 4
        for part in LASH_PARTS:
            out[m.part(part)] = 5
        return out

    def _new_material(self, name):
        mat = self.bpy.data.materials.new(name)
        mat.use_nodes = True
        nt = mat.node_tree
        bsdf = nt.nodes["Principled BSDF"]
        return mat, nt, bsdf

    def _value(self, nt, key, value):
        n = nt.nodes.new("ShaderNodeValue")
        n.outputs[0].default_value = value
        self.nodes[key] = n
        return n.outputs[0]

    def _rgb(self, nt, key, value):
        n = nt.nodes.new("ShaderNodeRGB")
        n.outputs[0].default_value = (*value, 1.0)
        self.nodes[key] = n
        return n.outputs[0]

    @staticmethod
    def _math(nt, op, a, b):
        n = nt.nodes.new("ShaderNodeMath")
        n.operation = op
        for k, v in enumerate((a, b)):
            if isinstance(v, (int, float)):
                n.inputs[k].default_value = v
            else:
                nt.links.new(v, n.inputs[k])
        return n.outputs[0]

    @staticmethod
    def _ramp(nt, value, lo, hi, invert=False):
        """smoothstep of ``value`` from lo to hi (lo/hi sockets or floats); 1 -> 0 when ``invert``."""
        n = nt.nodes.new("ShaderNodeMapRange")
        n.interpolation_type = "SMOOTHSTEP"
        nt.links.new(value, n.inputs["Value"])
        for name, v in (("From Min", lo), ("From Max", hi)):
            if isinstance(v, (int, float)):
                n.inputs[name].default_value = v
            else:
                nt.links.new(v, n.inputs[name])
        n.inputs["To Min"].default_value = 1.0 if invert else 0.0
        n.inputs["To Max"].default_value = 0.0 if invert else 1.0
        return n.outputs["Result"]

    @staticmethod
    def _mix(nt, fac, a, b, blend="MIX"):
        n = nt.nodes.new("ShaderNodeMix")
        n.data_type = "RGBA"
        n.blend_type = blend
        ins = [s for s in n.inputs if s.enabled]
        fac_in = [s for s in ins if s.name == "Factor"][0]
        a_in = [s for s in ins if s.name == "A"][0]
        b_in = [s for s in ins if s.name == "B"][0]
        if isinstance(fac, (int, float)):
            fac_in.default_value = fac
        else:
            nt.links.new(fac, fac_in)
        nt.links.new(a, a_in)
        nt.links.new(b, b_in)
        return [s for s in n.outputs if s.enabled and s.name == "Result"][0]

    def _attr(self, nt, name, kind="Fac"):
        n = nt.nodes.new("ShaderNodeAttribute")
        n.attribute_name = name
        return n.outputs[kind]

    def _noise(self, nt, scale, detail=3.0):
        n = nt.nodes.new("ShaderNodeTexNoise")
        nt.links.new(self._attr(nt, "rest", "Vector"), n.inputs["Vector"])
        n.inputs["Scale"].default_value = scale
        n.inputs["Detail"].default_value = detail
        return n.outputs["Fac"]

    def _material_skin(self):
        mat, nt, bsdf = self._new_material("skin")
        skin = self._rgb(nt, "skin", (0.5, 0.4, 0.3))
        var = self._value(nt, "skin_variation", 0.1)
        n1 = self._noise(nt, 0.6, 4.0)                       # blotches (noise on the rest shape, cm)
        shade = self._math(nt, "ADD", self._math(nt, "MULTIPLY", self._math(nt, "SUBTRACT", n1, 0.5), var), 1.0)
        col = self._mix(nt, 1.0, skin, self._combine(nt, shade), "MULTIPLY")
        # lips
        lipfield = self._math(nt, "ADD", self._attr(nt, "lip"), self._math(nt, "MULTIPLY", self._noise(nt, 3.0), 0.08))
        lipmask = self._ramp(nt, lipfield, -0.06, 0.04, invert=True)
        col = self._mix(nt, lipmask, col, self._rgb(nt, "lip", (0.4, 0.15, 0.15)))
        hair = self._rgb(nt, "hair", (0.05, 0.03, 0.02))
        # brows: hairy edge from fine noise, density from coarse noise
        bw = self._value(nt, "brow_width", 1.0)
        rel = self._math(nt, "ABSOLUTE", self._math(nt, "SUBTRACT", self._attr(nt, "brow_v"),
                                                    self._value(nt, "brow_offset", -0.6)), 0.0)
        browfield = self._math(nt, "ADD", self._math(nt, "DIVIDE", rel, self._attr(nt, "brow_w")),
                               self._attr(nt, "brow_end"))
        browfield = self._math(nt, "ADD", browfield,
                               self._math(nt, "MULTIPLY", self._math(nt, "SUBTRACT", self._noise(nt, 12.0, 2.0), 0.5), 0.6))
        browmask = self._ramp(nt, browfield, self._math(nt, "SUBTRACT", bw, 0.25), bw, invert=True)
        browmask = self._math(nt, "MULTIPLY", browmask, self._value(nt, "brow_density", 0.8))
        col = self._mix(nt, browmask, col, hair)
        # scalp hair
        hairfield = self._math(nt, "ADD", self._attr(nt, "hair"), self._math(nt, "MULTIPLY", self._noise(nt, 2.0), 1.0))
        hl = self._value(nt, "hairline", 0.0)
        hairmask = self._ramp(nt, hairfield, self._math(nt, "SUBTRACT", hl, 0.3), self._math(nt, "ADD", hl, 0.3))
        col = self._mix(nt, hairmask, col, hair)
        # lash line
        lw = self._value(nt, "lash_width", 0.08)
        lashmask = self._ramp(nt, self._attr(nt, "lash"), self._math(nt, "MULTIPLY", lw, 0.4), lw, invert=True)
        lashmask = self._math(nt, "MULTIPLY", lashmask, self._value(nt, "lash_density", 0.7))
        col = self._mix(nt, lashmask, col, self._rgb(nt, "lash", (0.01, 0.008, 0.006)))
        nt.links.new(col, bsdf.inputs["Base Color"])
        rough = self._value(nt, "roughness", 0.5)
        nt.links.new(self._math(nt, "ADD", rough, self._math(nt, "MULTIPLY", hairmask, 0.3)), bsdf.inputs["Roughness"])
        bsdf.inputs["Specular IOR Level"].default_value = 0.35
        return mat

    def _combine(self, nt, value):
        n = nt.nodes.new("ShaderNodeCombineColor")
        for k in range(3):
            nt.links.new(value, n.inputs[k])
        return n.outputs[0]

    def _flat_material(self, name, colour, roughness):
        mat, nt, bsdf = self._new_material(name)
        bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
        bsdf.inputs["Roughness"].default_value = roughness
        return mat, nt, bsdf

    def _material_mouth(self):
        return self._flat_material("mouth", (0.12, 0.025, 0.025), 0.6)[0]

    def _material_gums(self):
        return self._flat_material("gums", (0.45, 0.12, 0.12), 0.4)[0]

    def _material_teeth(self):
        return self._flat_material("teeth", (0.7, 0.65, 0.55), 0.3)[0]

    def _material_lash(self):
        mat, _, bsdf = self._flat_material("lash", (0.01, 0.008, 0.007), 0.6)
        if 0 < self.lashes < 1:
            bsdf.inputs["Alpha"].default_value = self.lashes
            self.scene.cycles.transparent_max_bounces = 8
        return mat

    def _material_eye(self):
        mat, nt, bsdf = self._new_material("eye")
        r = self._attr(nt, "eye")
        ir = self._value(nt, "iris_radius", 0.6)
        pr = self._value(nt, "pupil", 0.2)
        irismask = self._ramp(nt, r, self._math(nt, "SUBTRACT", ir, 0.04), ir, invert=True)
        ring = self._ramp(nt, r, self._math(nt, "SUBTRACT", ir, 0.15), ir)
        iris = self._rgb(nt, "iris", (0.1, 0.05, 0.02))
        streak = self._math(nt, "ADD", self._math(nt, "MULTIPLY", self._noise(nt, 8.0), 0.8), 0.6)
        iris_col = self._mix(nt, 1.0, iris, self._combine(nt, streak), "MULTIPLY")
        iris_col = self._mix(nt, self._math(nt, "MULTIPLY", ring, 0.6), iris_col, self._rgb(nt, "limbus", (0.01, 0.01, 0.01)))
        col = self._mix(nt, irismask, self._rgb(nt, "sclera", (0.7, 0.65, 0.6)), iris_col)
        pupilmask = self._ramp(nt, r, self._math(nt, "SUBTRACT", pr, 0.03), pr, invert=True)
        col = self._mix(nt, pupilmask, col, self._rgb(nt, "pupil_col", (0.005, 0.005, 0.005)))
        nt.links.new(col, bsdf.inputs["Base Color"])
        bsdf.inputs["Roughness"].default_value = 0.08
        bsdf.inputs["Specular IOR Level"].default_value = 0.6
        return mat

    def _world(self):
        bpy = self.bpy
        world = bpy.data.worlds.new("world")
        self.scene.world = world
        world.use_nodes = True
        nt = world.node_tree
        out = nt.nodes["World Output"]
        bg_cam = nt.nodes.new("ShaderNodeBackground")
        bg_light = nt.nodes.new("ShaderNodeBackground")
        self.nodes["ambient"] = bg_light
        path = nt.nodes.new("ShaderNodeLightPath")
        mix = nt.nodes.new("ShaderNodeMixShader")
        nt.links.new(path.outputs["Is Camera Ray"], mix.inputs[0])
        nt.links.new(bg_light.outputs[0], mix.inputs[1])
        nt.links.new(bg_cam.outputs[0], mix.inputs[2])
        nt.links.new(mix.outputs[0], out.inputs[0])
        # camera background: a colour modulated by low-frequency noise over view directions
        coord = nt.nodes.new("ShaderNodeTexCoord")
        noise = nt.nodes.new("ShaderNodeTexNoise")
        noise.noise_dimensions = "4D"
        nt.links.new(coord.outputs["Generated"], noise.inputs["Vector"])
        self.nodes["bg_noise_tex"] = noise
        col = nt.nodes.new("ShaderNodeRGB")
        self.nodes["background"] = col
        mixc = nt.nodes.new("ShaderNodeMix")
        mixc.data_type = "RGBA"
        mixc.blend_type = "MULTIPLY"
        self.nodes["bg_mix"] = mixc
        ins = [s for s in mixc.inputs if s.enabled]
        nt.links.new(col.outputs[0], [s for s in ins if s.name == "A"][0])
        nt.links.new(noise.outputs["Color"], [s for s in ins if s.name == "B"][0])
        nt.links.new([s for s in mixc.outputs if s.enabled and s.name == "Result"][0], bg_cam.inputs[0])

    # per sample --------------------------------------------------------------------------------
    def set_sample(self, vertices_cam: np.ndarray, frame: dict, app: dict) -> None:
        import colorsys  # noqa: PLC0415
        from mathutils import Vector  # noqa: PLC0415

        self.mesh.vertices.foreach_set("co", vertices_cam.astype(np.float32).ravel())
        self.mesh.update()
        w = self.size
        self.cam.data.lens = float(frame["focal"]) * 36.0 / w
        for key in ("skin", "lip", "hair", "iris", "sclera"):
            self.nodes[key].outputs[0].default_value = (*app[key].tolist(), 1.0)
        for key in ("skin_variation", "brow_width", "brow_offset", "brow_density", "lash_width", "lash_density", "hairline",
                    "pupil", "iris_radius", "roughness"):
            self.nodes[key].outputs[0].default_value = float(app[key])
        if float(app["grey"]):
            self.nodes["pupil_col"].outputs[0].default_value = (0.5, 0.5, 0.5, 1.0)
            self.nodes["limbus"].outputs[0].default_value = (0.5, 0.5, 0.5, 1.0)
        else:
            self.nodes["pupil_col"].outputs[0].default_value = (0.005, 0.005, 0.005, 1.0)
            self.nodes["limbus"].outputs[0].default_value = (0.01, 0.01, 0.01, 1.0)
        for ob, d, s, a in ((self.suns[0], app["key_dir"], app["key_strength"], app["key_angle"]),
                            (self.suns[1], app["fill_dir"], app["fill_strength"], 30.0)):
            # a sun shines along its local -z: point it from direction d (camera space) at the head
            ob.rotation_euler = Vector(d.tolist()).to_track_quat("Z", "Y").to_euler()
            ob.data.energy = float(s)
            ob.data.angle = float(np.radians(a))
        amb = self.nodes["ambient"]
        amb.inputs["Color"].default_value = (*(0.6 * app["ambient_tint"]).tolist(), 1.0)
        amb.inputs["Strength"].default_value = float(app["ambient"])
        rgb = colorsys.hsv_to_rgb(*app["background"].tolist())
        self.nodes["background"].outputs[0].default_value = (*rgb, 1.0)
        noise = self.nodes["bg_noise_tex"]
        noise.inputs["Scale"].default_value = float(app["bg_scale"])
        noise.inputs["W"].default_value = float(app["bg_seed"])
        [s for s in self.nodes["bg_mix"].inputs if s.enabled and s.name == "Factor"][0].default_value = float(app["bg_noise"])
        self.scene.view_settings.exposure = float(app["exposure"])

    def render(self, path: Path) -> None:
        self.scene.render.filepath = str(path)
        self.bpy.ops.render.render(write_still=True)


# -- observation ---------------------------------------------------------------------------------
class Observer:
    """The project's tracker on rendered images (one tracker; a shot cut before each still)."""

    def __init__(self):
        import _package  # noqa: PLC0415
        _package.ensure()
        from mimic.addon.tracking import estimators  # noqa: PLC0415
        from mimic.addon.tracking.tracker import FaceTracker  # noqa: PLC0415
        self._make = lambda: FaceTracker(estimators.create("mediapipe"))

    @staticmethod
    def _pick(tracks, n: int, gt_boxes: list[np.ndarray]) -> list[dict]:
        """Per frame, the track row whose landmark box overlaps the ground-truth face box most."""
        from mimic.addon.tracking.detection import box_iou  # noqa: PLC0415
        out: list[dict] = [{} for _ in range(n)]
        best = np.full(n, 0.05)
        for t in tracks:
            for row, f in enumerate(t.frames):
                iou = box_iou(t.box[row], gt_boxes[f])
                if iou > best[f]:
                    best[f] = iou
                    out[f] = {"obs_landmarks": t.landmarks[row], "obs_presence": t.presence[row],
                              "obs_detected": t.detected[row], "obs_rotation": t.rotation[row],
                              "obs_translation": t.translation[row], "obs_gaze": t.gaze[row],
                              "obs_coefficients": t.coefficients[row], "obs_box": t.box[row],
                              "obs_iou": iou}
        return out

    def observe(self, images: list[np.ndarray], gt_boxes: list[np.ndarray], video: bool) -> list[dict]:
        tracker = self._make()
        for i, img in enumerate(images):
            tracker.update(i, img, cut=not video and i > 0)
        return self._pick(tracker.finish(), len(images), gt_boxes)


def empty_observation() -> dict:
    from mimic.addon.channels import ARKIT_52  # noqa: PLC0415
    nan = np.nan
    return {"obs_landmarks": np.full((478, 3), nan, np.float32), "obs_presence": np.float32(0.0),
            "obs_detected": False, "obs_rotation": np.full(3, nan, np.float32),
            "obs_translation": np.full(3, nan, np.float32), "obs_gaze": np.full((2, 2), nan, np.float32),
            "obs_coefficients": np.full(len(ARKIT_52), nan, np.float32), "obs_box": np.full(4, nan, np.float32),
            "obs_iou": 0.0}


# -- driver ----------------------------------------------------------------------------------------
def gt_box(model: ICTModel, cam: np.ndarray, frame: dict) -> np.ndarray:
    """Image box of the projected face area (the "Narrow face area" vertices)."""
    ids = model.part("Narrow face area")
    w, h = frame["image_size"]
    uv = P.project(cam[ids], frame["focal"], w, h)
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def sample_path(split: str, index: int) -> Path:
    return CACHE / split / f"{index:05d}"


def _save(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **data)
    tmp.replace(path.with_suffix(".npz"))


def _record(split: str, index: int, seed: int, frame: dict, app: dict) -> dict:
    rec = {"split": split, "index": index, "seed": seed}
    for k, v in frame.items():
        rec[k] = np.asarray(v)
    for k, v in app.items():
        rec["app_" + k] = np.asarray(v)
    return rec


def render_split(split: str, start: int, count: int, seed: int, size: int, samples: int, threads: int,
                 observe: bool = True, lashes: float = 0.0) -> None:
    model = ICTModel()
    rig = EyeRig(model)
    out = CACHE / split
    out.mkdir(parents=True, exist_ok=True)
    todo = [i for i in range(start, start + count) if not sample_path(split, i).with_suffix(".npz").exists()]
    scene = Scene(model, size, samples, threads, lashes) if todo else None
    times = []
    for i in todo:
        frame, app = sample(split, i, seed, size)
        cam = P.camera_vertices(model, rig, frame)
        base = sample_path(split, i)
        t0 = time.perf_counter()
        scene.set_sample(cam, frame, app)
        scene.render(base.with_suffix(".png"))
        dt = time.perf_counter() - t0
        times.append(dt)
        rec = _record(split, i, seed, frame, app)
        rec.update(render_seconds=dt, render_samples=samples, render_lashes=float(lashes), gt_box=gt_box(model, cam, frame))
        _save(base, rec)
        print(f"{split} {i}: {dt:.2f} s", flush=True)
    if times:
        print(f"rendered {len(times)} in {sum(times):.1f} s ({np.mean(times):.2f} s each)", flush=True)
    if observe:
        observe_split(split, start, count)


def observe_split(split: str, start: int, count: int, force: bool = False) -> None:
    """Add the tracker's reading (obs_*) to every rendered sample of the range that lacks one."""
    import cv2  # noqa: PLC0415
    indices = [i for i in range(start, start + count) if sample_path(split, i).with_suffix(".npz").exists()]
    if split in SEQUENCE_SPLITS:   # whole sequences only, in order
        seqs = sorted({i // VAL_FRAMES for i in indices})
        groups = [list(range(s * VAL_FRAMES, (s + 1) * VAL_FRAMES)) for s in seqs]
        groups = [g for g in groups if all(sample_path(split, i).with_suffix(".npz").exists() for i in g)]
    else:
        groups = [[i] for i in indices]
    pending = []
    for g in groups:
        with np.load(sample_path(split, g[0]).with_suffix(".npz")) as z:
            done = "obs_landmarks" in z.files
        if force or not done:
            pending.append(g)
    if not pending:
        return
    obs = Observer()
    t0, n = time.perf_counter(), 0
    for chunk in (pending if split in SEQUENCE_SPLITS else [sum(pending[k:k + 50], []) for k in range(0, len(pending), 50)]):
        images = [cv2.imread(str(sample_path(split, i).with_suffix(".png"))) for i in chunk]
        recs = [dict(np.load(sample_path(split, i).with_suffix(".npz"))) for i in chunk]
        res = obs.observe(images, [r["gt_box"] for r in recs], video=split in SEQUENCE_SPLITS)
        for i, rec, r in zip(chunk, recs, res):
            rec.update(empty_observation())
            rec.update(r)
            rec["obs_found"] = bool(r)
            _save(sample_path(split, i), rec)
        n += len(chunk)
    print(f"observed {n} images in {time.perf_counter() - t0:.1f} s", flush=True)


def collect(split: str) -> Path:
    """Stack every observed sample of a split into ``.cache/ict_renders/<split>.npz``."""
    files = sorted((CACHE / split).glob("[0-9][0-9][0-9][0-9][0-9].npz"))
    recs = []
    for f in files:
        with np.load(f) as z:
            if "obs_landmarks" in z.files:
                recs.append({k: z[k] for k in z.files})
    if not recs:
        raise SystemExit(f"nothing observed in {CACHE / split}")
    common = set(recs[0]).intersection(*recs[1:])     # e.g. render_lashes is absent from older samples
    keys = [k for k in recs[0] if k in common and k not in ("split", "seed")]
    data = {k: np.stack([np.asarray(r[k]) for r in recs]) for k in keys}
    data["split"] = np.array(split)
    data["seed"] = np.asarray(recs[0]["seed"])
    path = CACHE / f"{split}.npz"
    np.savez_compressed(path, **data)
    print(f"{path}: {len(recs)} samples", flush=True)
    return path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", choices=sorted(SPLITS), default="train")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--count", type=int, default=None, help="samples (default: train 300, val 320, seqdev 800, neutral 24, grey 8)")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-observe", action="store_true")
    ap.add_argument("--observe-only", action="store_true")
    ap.add_argument("--reobserve", action="store_true", help="recompute obs_* for existing renders")
    ap.add_argument("--collect", action="store_true", help="stack the split into .cache/ict_renders/<split>.npz")
    ap.add_argument("--lashes", type=float, default=0.0,
                    help="opacity of the eyelash cards (0: not rendered, as the committed datasets); use with --cache")
    ap.add_argument("--cache", default=None, help="cache folder (default .cache/ict_renders)")
    a = ap.parse_args(argv)
    if a.cache:
        global CACHE
        CACHE = Path(a.cache)
    elif a.lashes:
        ap.error("--lashes needs --cache: renders with lashes must not mix with the committed datasets")
    count = a.count if a.count is not None else {"train": 300, "val": VAL_SEQUENCES * VAL_FRAMES,
                                                  "seqdev": SEQDEV_SEQUENCES * VAL_FRAMES,
                                                  "neutral": 24, "grey": 8}[a.split]
    if a.observe_only or a.reobserve:
        observe_split(a.split, a.start, count, force=a.reobserve)
    elif not a.collect:
        render_split(a.split, a.start, count, a.seed, a.size, a.samples, a.threads, observe=not a.no_observe,
                     lashes=a.lashes)
    if a.collect:
        collect(a.split)


if __name__ == "__main__":
    main()
