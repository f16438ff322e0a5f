"""ExprGen and C-MLP end to end in real bpy on the shared Jeeliz animals and the obama track:
baking, name blindness, the model cache, refusals that leave the scene as it was, and a C-MLP
secondary (koala -> lapin). Libraries are built with 300 random mixtures to keep the file short."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import SHARED, need, open_blend  # noqa: E402

from mimic.addon.errors import InputError  # noqa: E402
from mimic.addon.methods.exprgen import features as F  # noqa: E402
from mimic.operators import api  # noqa: E402
from mimic.operators import character_analysis as ca  # noqa: E402

OPTS = {"samples": 300}
SAMPLES = OPTS["samples"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("exprgen-cache")


def key_names(obj) -> list[str]:
    return [kb.name for kb in obj.data.shape_keys.key_blocks[1:]]


def baked(obj, names) -> np.ndarray:
    """(frames, len(names)) the keyed values of shape keys ``names`` (every frame is keyed: no reduce)."""
    ad = obj.data.shape_keys.animation_data
    assert ad is not None and ad.action is not None
    fcurves = {}
    for layer in ad.action.layers:
        for strip in layer.strips:
            for fc in strip.channelbag(ad.action_slot).fcurves:
                fcurves[fc.data_path] = fc
    cols = []
    for n in names:
        fc = fcurves[f'key_blocks["{n}"].value']
        co = np.empty(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        cols.append(co.reshape(-1, 2)[:, 1])
    return np.stack(cols, 1)


def corr(a, b) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def run(tracks, target, cache, **kw):
    """prepare + retarget with ExprGen; returns (report, built method)."""
    _, _, built = api.prepare(target, method="exprgen", method_options=OPTS, cache_dir=cache, **kw)
    return api.retarget(tracks, target, method="exprgen", method_options=OPTS, built=built), built


@pytest.fixture(scope="module")
def koala_run(characters, cache, obama_tracks):
    open_blend(characters / "koala.blend")
    obj = bpy.data.objects["koala"]
    names = key_names(obj)
    report, built = run(obama_tracks, "koala", cache)
    ids = built.library.landmark_ids
    return {"names": names, "values": baked(obj, names), "report": report, "built": built,
            "landmarks": {n: int(i) for n, i in zip(F.LANDMARKS, ids) if i >= 0}}


def test_koala_bakes_all_keys_with_what_the_keys_do(koala_run):
    report, values, names = koala_run["report"], koala_run["values"], koala_run["names"]
    assert len(names) == 11
    assert sorted(report["channels_keyed"]) == sorted(f"koala:{n}" for n in names)
    assert report["frames_keyed"] == len(values) > 40
    assert np.isfinite(values).all() and values.min() >= 0 and values.max() <= 1
    std = dict(zip(names, values.std(0)))
    # obama talks and blinks: measured std mouthOpen 0.13, eyeLeftClose 0.27, eyeRightClose 0.24
    assert std["mouthOpen"] > 0.05 and std["eyeLeftClose"] > 0.1 and std["eyeRightClose"] > 0.1, std
    ex = report["exprgen"]
    assert ex["cached"] is False and Path(ex["model"]).exists()
    assert ex["library_poses"] == 1 + 11 * 4 + SAMPLES
    summary = ex["controls"]
    assert summary["koala:mouthOpen"].startswith("mouth_opening +")
    assert summary["koala:eyeLeftClose"].startswith("eyelid_opening_left -")
    assert summary["koala:eyeRightClose"].startswith("eyelid_opening_right -")
    # the asset's brow keys are named from the viewer: "eyeBrowLeftUp" moves the koala's own right
    # brow (its vertices have X < 0); the summary follows the geometry, not the name
    assert summary["koala:eyeBrowLeftUp"].startswith("brow_height_right +")
    assert summary["koala:eyeBrowRightUp"].startswith("brow_height_left +")
    assert report["landmarks_missing"] == []


def test_name_blind_copy_gives_the_same_animation(koala_run, characters, cache, obama_tracks):
    names, v1 = koala_run["names"], koala_run["values"]
    perm = np.random.default_rng(0).permutation(len(names))
    new = {n: f"k{perm[i]:02d}" for i, n in enumerate(names)}

    # 1. every key renamed (names assigned in shuffled order, key order kept): the names enter only the
    # cache key, so the library is rebuilt from the same geometry and landmark vertices and the
    # deterministic model gives the same values (measured: max difference 0.0)
    open_blend(characters / "koala.blend")
    obj = bpy.data.objects["koala"]
    for n in names:
        obj.data.shape_keys.key_blocks[n].name = new[n]
    lm = {"koala": koala_run["landmarks"]}      # the first run's automatic landmarks (saves the renders)
    report, built = run(obama_tracks, "koala", cache, landmarks=lm)
    assert built.build_report["exprgen"]["cached"] is False                 # a new model, not the old file
    assert built.build_report["exprgen"]["model"] != koala_run["report"]["exprgen"]["model"]
    v2 = baked(obj, [new[n] for n in names])
    assert v2.shape == v1.shape
    np.testing.assert_allclose(v2, v1, atol=1e-5)

    # 2. ... and the keys also moved into the order of their new names: another column order gives
    # other random mixtures in the library, so another (still deterministic) model; per key the
    # animation must still correlate with the original-name run's
    kbs = obj.data.shape_keys.key_blocks
    bpy.context.view_layer.objects.active = obj
    for pos, target in enumerate(sorted(new.values()), start=1):
        obj.active_shape_key_index = [k.name for k in kbs].index(target)
        while obj.active_shape_key_index > pos:
            bpy.ops.object.shape_key_move(type="UP")
    assert [k.name for k in kbs][1:] == sorted(new.values())
    obj.data.shape_keys.animation_data_clear()
    _, built3 = run(obama_tracks, "koala", cache, landmarks=lm)
    v3 = baked(obj, [new[n] for n in names])
    per_key = {n: corr(v1[:, i], v3[:, i]) for i, n in enumerate(names)}
    print("name-blind (reordered) per-key correlation:", {k: round(c, 3) for k, c in per_key.items()})
    pooled = corr(v1.ravel(), v3.ravel())
    print(f"name-blind (reordered) pooled correlation: {pooled:.3f}")
    moving = [n for i, n in enumerate(names) if v1[:, i].std() > 0.05]
    # measured: the smiles, mouthOpen and the eye keys move (std 0.10 - 0.23; the brow keys 0.03 or less:
    # obama's brows move less than the track's jitter); per key 0.87 - 1.0 (mouthOpen 0.998, eyes 0.995 /
    # 0.998), the barely used brow keys lowest
    assert len(moving) >= 5
    assert min(per_key[n] for n in moving) > 0.5, per_key
    assert min(per_key[n] for n in ("mouthOpen", "eyeLeftClose", "eyeRightClose")) > 0.9, per_key
    assert pooled > 0.8                                       # measured 0.99
    assert built3.build_report["exprgen"]["controls"][f"koala:{new['mouthOpen']}"].startswith("mouth_opening +")


def test_cache_reused_then_invalidated_by_a_slider_range(koala_run, characters, cache):
    open_blend(characters / "koala.blend")
    _, _, again = api.prepare("koala", method="exprgen", method_options=OPTS, cache_dir=cache)
    first = koala_run["report"]["exprgen"]
    assert again.build_report["exprgen"]["cached"] is True
    assert again.build_report["exprgen"]["model"] == first["model"]
    np.testing.assert_array_equal(again.model.space.jac, koala_run["built"].model.space.jac)
    bpy.data.objects["koala"].data.shape_keys.key_blocks["mouthOpen"].slider_max = 2.0
    lm = {"koala": koala_run["landmarks"]}
    _, _, changed = api.prepare("koala", method="exprgen", method_options=OPTS, cache_dir=cache, landmarks=lm)
    assert changed.build_report["exprgen"]["cached"] is False
    assert changed.build_report["exprgen"]["model"] != first["model"]
    assert changed.model.space.hi[[c.name for c in changed.controls].index("mouthOpen")] == 2.0
    _, _, same = api.prepare("koala", method="exprgen", method_options=OPTS, cache_dir=cache, landmarks=lm)
    assert same.build_report["exprgen"]["cached"] is True
    assert same.build_report["exprgen"]["model"] == changed.build_report["exprgen"]["model"]


def snapshot(scene=None) -> dict:
    scene = scene or bpy.context.scene
    keys = {}
    for o in bpy.data.objects:
        if o.type == "MESH" and o.data.shape_keys is not None:
            for kb in o.data.shape_keys.key_blocks:
                keys[f"{o.name}:{kb.name}"] = (round(kb.value, 6), kb.slider_min, kb.slider_max)
    r = scene.render
    return {"objects": sorted(o.name for o in bpy.data.objects), "cameras": len(bpy.data.cameras),
            "lights": len(bpy.data.lights), "actions": sorted(a.name for a in bpy.data.actions),
            "camera": scene.camera.name if scene.camera else None, "engine": r.engine,
            "resolution": (r.resolution_x, r.resolution_y, r.resolution_percentage), "filepath": r.filepath,
            "frames": (scene.frame_start, scene.frame_end, scene.frame_current), "keys": keys,
            "hidden": sorted(o.name for o in bpy.data.objects if o.hide_render),
            "images": len(bpy.data.images)}


def refused(match: str, *args, **kwargs) -> str:
    before = snapshot()
    with pytest.raises(InputError, match=match) as err:
        api.prepare(*args, **kwargs)
    assert snapshot() == before
    return str(err.value)


def test_bad_input_is_refused_and_leaves_the_scene(characters, cache, tmp_path):
    open_blend(characters / "koala.blend")
    blank = bpy.data.objects.new("Blank", bpy.data.meshes.new("Blank"))
    bpy.context.scene.collection.objects.link(blank)
    refused("no shape keys", "Blank", method="exprgen", method_options=OPTS, cache_dir=cache)

    bad = tmp_path / "koala_landmarks.json"
    bad.write_text(json.dumps({"format": "mimic-character-landmarks", "version": 1,
                               "vertices": {"nose_tip": 999999}}))
    msg = refused("999999", "koala", method="exprgen", method_options=OPTS, cache_dir=cache,
                  landmarks={"koala": str(bad)})
    assert "out of range" in msg and "nose_tip" in msg

    msg = refused("primary", "koala", method="cmlp", cache_dir=cache, library_mixtures=SAMPLES)
    assert "--method exprgen --secondary koala" in msg

    open_blend(characters / "robot_expressive.blend")
    msg = refused("landmark vertices missing", "RobotExpressive", method="exprgen", method_options=OPTS,
                  cache_dir=cache)
    assert "--landmarks RobotExpressive=" in msg
    for name in ("eye_outer_left", "eye_outer_right", "nose_tip", "lip_upper", "lip_lower"):
        assert name in msg


def test_cmlp_secondary_follows_the_primary(characters, cache, obama_tracks):
    open_blend(characters / "koala.blend")
    lapin_file = str(characters / "lapin.blend")
    bpy.ops.wm.append(filepath=lapin_file + "/Object/lapin", directory=lapin_file + "/Object/", filename="lapin")
    koala, lapin = bpy.data.objects["koala"], bpy.data.objects["lapin"]
    assert tuple(koala.location) == tuple(lapin.location)    # both stand at the origin, one hides the other
    _, _, primary = api.prepare("koala", method="exprgen", method_options=OPTS, cache_dir=cache)
    _, _, secondary = api.prepare("lapin", method="cmlp", primary=primary, cache_dir=cache,
                                  library_mixtures=SAMPLES)
    # lapin's landmarks are found on a render of the lapin alone, not of the koala standing in front
    lapin_lib = api.pose_library(lapin, method="exprgen", cache_dir=cache, samples=SAMPLES)[0]
    face_ids = dict(zip(F.LANDMARKS, lapin_lib.landmark_ids.tolist()))
    hidden = []
    try:
        koala.hide_render = True
        hidden.append(koala)
        alone = ca.auto_landmarks(lapin).vertices
    finally:
        for o in hidden:
            o.hide_render = False
    # the same points, but for those the pose library's brow check moved by what the controls do (noted)
    checked = {n.split(":", 1)[0] for n in lapin_lib.metadata.get("notes", []) if n.startswith("brow_")}
    assert checked <= {"brow_inner_left", "brow_inner_right", "brow_outer_left", "brow_outer_right"}
    assert {k: v for k, v in face_ids.items() if k not in checked} == \
        {k: v for k, v in alone.items() if k not in checked}
    api.retarget(obama_tracks, "koala", method="exprgen", method_options=OPTS, built=primary)
    report = api.retarget(obama_tracks, "lapin", method="cmlp", built=secondary)
    names = key_names(lapin)
    assert sorted(report["channels_keyed"]) == sorted(f"lapin:{n}" for n in names) and len(names) == 11
    assert report["cmlp"]["primary"] == "koala" and report["cmlp"]["hidden"] == 11
    vk, vl = baked(koala, names), baked(lapin, names)
    assert vk.shape == vl.shape and np.isfinite(vl).all() and vl.min() >= 0 and vl.max() <= 1

    # what the two faces do, frame by frame: each character evaluated at its baked values, its
    # landmark points -> the geometric features
    koala_lib = api.pose_library(koala, method="exprgen", cache_dir=cache, samples=SAMPLES)[0]
    fk = F.geometric_features(F.character_points(
        ca.evaluate_poses(koala, primary.controls, vk, koala_lib.landmark_ids)))
    fl = F.geometric_features(F.character_points(
        ca.evaluate_poses(lapin, secondary.controls, vl, lapin_lib.landmark_ids)))
    geo = {n: corr(fk[:, i], fl[:, i]) for i, n in enumerate(F.FEATURE_NAMES)}
    keys = {n: corr(vk[:, i], vl[:, i]) for i, n in enumerate(names)}
    print("C-MLP koala -> lapin, geometric feature correlation:", {k: round(v, 3) for k, v in geo.items()})
    print("C-MLP koala -> lapin, same-name key correlation:", {k: round(v, 3) for k, v in keys.items()})
    # measured (the matching weighs the seven primary signals fully, the mouth opening 1.5 times:
    # features.MOUTH_WEIGHT): the lapin's mouth opens with the koala's (0.985), its eyes blink with the
    # koala's (0.997 / 0.998), its right corner follows (0.79). Its left corner goes against the koala's
    # (-0.35; 0.57 at mouth weight 1): on obama the koala's left corner drops as its mouth opens, and
    # the lapin's only mouth-opening shape lifts both corners - the cost of lip sync first
    # (docs/exprgen.md). Brows are not asserted (the lapin's brow-up keys barely raise its brow points).
    assert geo["eyelid_opening_left"] > 0.9 and geo["eyelid_opening_right"] > 0.9, geo
    assert geo["mouth_opening"] > 0.9, geo
    assert max(geo["lip_corner_height_left"], geo["lip_corner_height_right"]) > 0.6, geo
    # the keys that do the same on both animals follow by name too (measured eyes 1.00 / 1.00,
    # mouthOpen 0.985)
    assert keys["eyeLeftClose"] > 0.9 and keys["eyeRightClose"] > 0.9 and keys["mouthOpen"] > 0.9, keys
