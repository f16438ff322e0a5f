"""The ``cyclegan`` retargeting method (seed thesis ch. 7, issue 10): face crop → position map → mesh → keys.

Built with a trained model folder (``--model DIR``: ``model.CycleganModel``, made by ``cli.py character
train-cyclegan``), it cuts each frame's aligned face crop from the source clip (the tracker's
landmarks place it: ``crops.align``, exactly as in training), runs the generator G_A→B
(onnxruntime), decodes the predicted position map to the character's vertices and projects them
onto its controls: the least-squares blend of each control's displacement, every value within its
slider range (non-negative for 0..1 shape keys), optionally only the controls the user keeps. The
result is ordinary key values, filtered and baked as every method's. With ``cyclegan_output``
"meshcache" the decoded mesh itself is handed on too (``Solution.vertices``): the bake writes it to a
PC2 file next to the .blend and plays it with a Mesh Cache modifier over the keys
(``operators/meshcache.py``). bpy-free.
"""
from __future__ import annotations

import time

import numpy as np

from ...errors import InputError
from ...retarget.core import Method, Option, Solution, register
from . import crops as C
from .model import CycleganModel


def _keep_mask(model: CycleganModel, text: str) -> np.ndarray | None:
    names = [t.strip() for t in str(text or "").split(",") if t.strip()]
    if not names:
        return None
    short = [k.split(":", 1)[-1] for k in model.keys]
    unknown = [n for n in names if n not in short and n not in model.keys]
    if unknown:
        raise InputError(f"--cyclegan-keep names {', '.join(unknown)}, not controls of the model "
                         f"(controls: {', '.join(short)})")
    return np.array([k in names or s in names for k, s in zip(model.keys, short)])


@register
class CycleganMethod(Method):
    """Human face image → the character's whole mesh (CycleGAN on UV position maps) → its shape keys."""
    name = "cyclegan"
    label = "CycleGAN (position maps)"
    description = ("Translate the actor's face image into the character's mesh with a trained CycleGAN, "
                   "then fit the character's shape keys to that mesh")
    needs_library = False
    filter_outputs = True
    options = (
        Option("model", "path", "", "folder of a trained cyclegan model (cli.py character train-cyclegan "
               "--out DIR)", label="Model"),
        Option("cyclegan_output", "enum", "shapekeys", "what the predicted mesh becomes: the shape-key projection "
               "(editable keys, filtered and baked as usual) or a mesh cache (every vertex as the network made it: a "
               "PC2 file next to the .blend and a Mesh Cache modifier over the projected keys)", label="Output",
               choices=(("shapekeys", "Shape Keys", "the least-squares projection onto the shape keys: editable keys"),
                        ("meshcache", "Mesh Cache", "every vertex as predicted: a PC2 file next to the .blend, played "
                         "by a Mesh Cache modifier (the projected keys are baked under it)"))),
        Option("cyclegan_keep", "str", "", "only these controls move (comma-separated shape-key names; "
               "empty: all)", label="Keep Controls"),
    )

    def __init__(self, character, settings, model: CycleganModel, controls, keep, report):
        super().__init__(character, settings)
        self.model, self.controls, self.keep, self.build_report = model, controls, keep, report

    @classmethod
    def build(cls, character, settings=None, obj=None, **_):
        settings = cls.settings(settings)
        if not settings["model"]:
            raise InputError(f"'{character.name}': --method cyclegan needs a trained model: --model DIR "
                             f"(cli.py character train-cyclegan --blend B --target {character.name} --video V "
                             f"--out DIR)")
        model = CycleganModel.load(settings["model"])
        controls = character.find_all(model.keys, lambda key: (
            f"the cyclegan model {settings['model']} was trained for '{model.character}': control {key} is not on "
            f"'{character.name}' (train one for this character)"))
        vertices = getattr(getattr(obj, "data", None), "vertices", None)
        if vertices is not None and len(vertices) != len(model.codec.neutral):
            raise InputError(f"the cyclegan model {settings['model']} is for a mesh of {len(model.codec.neutral)} "
                             f"vertices; '{character.name}' has {len(vertices)}")
        keep = _keep_mask(model, settings["cyclegan_keep"])
        report = {"cyclegan": {"model": str(model.folder), "trained_for": model.character,
                               "map_size": model.size, "metrics": model.meta.get("metrics", {}),
                               "keep": None if keep is None else [c.name for c, k in zip(controls, keep) if k]}}
        return cls(character, settings, model, controls, keep, report)

    def crops(self, source) -> tuple[np.ndarray, np.ndarray]:
        """(frames, crops) of the source track, cut from its clip."""
        try:
            return C.track_crops(source.tracks, source.track, self.model.crop_size)
        except InputError as exc:
            raise InputError(f"--method cyclegan reads the face from the clip's frames: {exc}") from None

    def solve(self, source):
        frames, crops = self.crops(source)
        t0 = time.perf_counter()
        maps = self.model.maps(crops)
        t_net = time.perf_counter() - t0
        verts, values, unfolded = self.model.solve_maps(maps, self.keep)
        out = np.full((source.frame_count, len(self.controls)), np.nan)
        out[frames] = values
        disp = np.linalg.norm((verts - self.model.codec.neutral[None]).reshape(len(verts), -1), axis=1)
        resid = np.linalg.norm((self.model.reconstruct(values) - verts).reshape(len(verts), -1), axis=1)
        rel = resid / np.maximum(disp, 1e-12)
        report = dict(self.build_report)
        vertices = None
        if self.settings_["cyclegan_output"] == "meshcache":
            vertices = np.full((source.frame_count, *verts.shape[1:]), np.nan, np.float32)
            vertices[frames] = verts
        report["cyclegan"] = dict(report["cyclegan"], frames=int(len(frames)), output=self.settings_["cyclegan_output"],
                                  network_ms_per_frame=round(1000 * t_net / max(len(frames), 1), 2),
                                  unfolded_frames=unfolded,
                                  projection_residual_median=float(np.median(rel)) if len(rel) else None)
        return Solution(list(self.controls), out, report, vertices=vertices)
