"""ExprGen's per-character model and C-MLP on synthetic characters (no bpy).

A synthetic face (the ICT neutral at the 20 named points, in Blender axes) has four controls that
move known points: ``mouthOpen`` drops the lower lip and the chin, ``eyeCloseL`` lowers the upper
lid of the face's own left eye, ``browUpR`` raises the right brow, ``nothing`` moves no point. The
pose library is ``library.sample_poses`` evaluated linearly; the model is trained with the shipped
human bank. The tests check what the controls are found to do, that human features drive the right
control on the right side, the model file round trip, the cache key, C-MLP to a second character
with the controls in the mirrored order, and the refusals."""
from __future__ import annotations

import numpy as np
import pytest

from support import ROOT

from mimic.addon.errors import InputError
from mimic.addon.methods.exprgen import features as F
from mimic.addon.methods.exprgen import learn
from mimic.addon.methods.exprgen import library as lib
from mimic.addon.methods.exprgen import method as EM
from mimic.addon.methods.exprgen import model as M
from mimic.addon.retarget.character import SHAPE_KEY, Character, Control

BANK = ROOT / "models" / "trained" / "exprgen_human_bank.npz"

# the ICT neutral at the 20 points, face convention (cm; x = the face's own left, y up, z forward)
from synthetic_face import FACE  # noqa: E402
# what each control does at full strength (face convention, cm)
EFFECTS = {
    "mouthOpen": {"lip_lower": (0, -1.4, -0.2), "chin": (0, -1.4, -0.3)},
    "eyeCloseL": {"eyelid_upper_left": (0, -1.0, 0)},
    "browUpR": {"brow_inner_right": (0, 0.9, 0), "brow_outer_right": (0, 0.9, 0)},
    "nothing": {},
}
ORDER = ("mouthOpen", "eyeCloseL", "browUpR", "nothing")
MIRRORED = ORDER[::-1]


def to_blender(p):
    """face convention (x, y, z) -> Blender (X, Y, Z) = (x, -z, y) (the inverse of character_points)."""
    p = np.asarray(p, np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1)


def make_library(names=ORDER, obj="synth", scale=1.0, effects=EFFECTS, gain=1.0, n_random=64, hashed=True,
                 missing=()):
    """(controls, PoseLibrary) of a synthetic character; ``names``: the controls in column order."""
    controls = [Control(SHAPE_KEY, obj, n, minimum=0.0, maximum=1.0) for n in names]
    neutral = np.array([FACE[n] for n in F.LANDMARKS], np.float64) * scale
    deltas = np.zeros((len(names), len(F.LANDMARKS), 3))
    for c, n in enumerate(names):
        for point, d in effects[n].items():
            deltas[c, F.LANDMARKS.index(point)] = np.asarray(d) * scale * gain
    values = lib.sample_poses(controls, n_random=n_random, seed=0)
    pts = neutral[None] + np.einsum("pc,cld->pld", values.astype(np.float64), deltas)
    lm = to_blender(pts).astype(np.float32)
    ids = np.arange(len(F.LANDMARKS), dtype=np.int32)
    for n in missing:
        ids[F.LANDMARKS.index(n)] = -1
        lm[:, F.LANDMARKS.index(n)] = np.nan
    meta = {}
    if hashed:
        meta = lib.new_metadata(lib.character_hash(lm[0], 10, controls, f"gain={gain};scale={scale}"), object=obj)
    library = lib.PoseLibrary(keys=[c.key for c in controls], values=values, landmarks=lm, region=lm.astype(np.float16),
                              region_ids=ids.copy(), neutral=lm[0], landmark_ids=ids,
                              landmark_confidence=(ids >= 0).astype(np.float32), metadata=meta)
    return controls, library


SETTINGS = {"use_coefficients": False, "hidden": 32}


@pytest.fixture(scope="module")
def bank():
    if not BANK.exists():
        pytest.fail(f"{BANK} is missing: run the set-up command (training/build_exprgen_bank.py)")
    return learn.load_bank()


@pytest.fixture(scope="module")
def synth(bank):
    controls, library = make_library()
    space = M.character_space(library, controls, bank)
    return controls, library, space, M.train(space, bank, SETTINGS)


def human(bank, **features):
    """(1, F) human features relative to neutral: ``name=k`` sets k × the human reach of that feature
    (``features.coefficient_reach``: 1 = the farthest one coefficient moves it)."""
    scale = F.coefficient_reach()
    row = np.zeros((1, len(F.FEATURE_NAMES)), np.float32)
    for name, k in features.items():
        row[0, F.F_INDEX[name]] = k * scale[F.F_INDEX[name]]
    return row


def col(name, names=ORDER) -> int:
    return list(names).index(name)


def test_character_space_finds_what_each_control_does(synth):
    _controls, _library, space, model = synth
    summary = space.control_summary()
    assert list(summary) == ["synth:" + n for n in ORDER]
    assert summary["synth:nothing"] == "no measurable effect on the face features"
    assert np.abs(space.jac[col("nothing")] * space.weight).max() < 0.05
    mouth, eye, brow = summary["synth:mouthOpen"], summary["synth:eyeCloseL"], summary["synth:browUpR"]
    assert "mouth_opening +" in mouth and "chin_height -" in mouth
    assert "eyelid_opening_left -" in eye and "right" not in eye
    assert "brow_height_right +" in brow and "left" not in brow
    # features no control moves (the nostrils, the mouth corners) are not used
    w = dict(zip(F.FEATURE_NAMES, space.weight))
    for unused in ("nose_width", "nostril_height", "mouth_width", "lip_corner_height_left", "eyelid_opening_right",
                   "brow_height_left"):
        assert w[unused] == 0, unused
    for used in ("mouth_opening", "chin_height", "eyelid_opening_left", "brow_height_right"):
        assert w[used] > 0, used
    assert set(model.metrics["features_used"]) == {n for n, v in w.items() if v > 0}
    assert model.metrics["library_poses"] == len(space.u) and model.metrics["bank_entries"] > 1000


def test_human_features_drive_the_right_control_on_the_right_side(synth, bank):
    _controls, _library, space, model = synth
    rows = np.concatenate([
        human(bank),                               # 0 neutral
        human(bank, mouth_opening=1.0),            # 1 the lips part (the jaw stays)
        human(bank, mouth_opening=1.0, chin_height=-1.0),   # 2 the jaw drops
        human(bank, eyelid_opening_left=-1.0),     # 3 the subject's own left eye closes
        human(bank, eyelid_opening_right=-1.0),    # 4 ... the right eye
        human(bank, brow_height_right=1.0),        # 5 the right brow up
        human(bank, brow_height_left=1.0),         # 6 the left brow up
    ])
    v = model.predict(rows, None)
    assert v.shape == (7, 4) and np.all((v >= 0) & (v <= 1))
    m, e, b, n = (col(k) for k in ORDER)
    # measured: neutral <= 0.03; lips 0.95; jaw 0.97; left eye 0.93; right brow 0.97; off-target <= 0.036
    assert v[0].max() < 0.1, v[0]                                    # neutral stays near neutral
    assert v[1, m] > 0.3 and max(v[1, e], v[1, b]) < 0.1, v[1]
    assert v[2, m] > 0.7 and max(v[2, e], v[2, b]) < 0.1, v[2]
    assert v[3, e] > 0.7 and max(v[3, m], v[3, b]) < 0.1, v[3]
    assert v[4, e] < 0.1, v[4]                                        # the other eye: sides never swapped
    assert v[5, b] > 0.7 and max(v[5, m], v[5, e]) < 0.1, v[5]
    assert v[6, b] < 0.1, v[6]
    # the control that does nothing is never driven, over the whole human bank either
    assert v[:, n].max() < 0.05
    assert model.predict(np.asarray(bank["features"], np.float32), None)[:, n].max() < 0.05
    # stronger expression, stronger control (monotone along the mouth opening)
    ramp = model.predict(np.concatenate([human(bank, mouth_opening=k) for k in (0.25, 0.5, 0.75, 1.0)]), None)[:, m]
    assert np.all(np.diff(ramp) > 0), ramp
    # a NaN frame gives a NaN row, not a guess
    bad = human(bank, mouth_opening=1.0)
    bad[0, 0] = np.nan
    assert np.isnan(model.predict(bad, None)).all()


def test_model_with_coefficients_and_file_roundtrip(synth, bank, tmp_path):
    _controls, _library, space, model = synth
    rng = np.random.default_rng(0)
    x = rng.normal(0, 1, (50, len(F.FEATURE_NAMES))).astype(np.float32) * np.asarray(bank["scale"])
    path = model.save(tmp_path / "m.exprgen.npz")
    back = M.ExprgenModel.load(path)
    np.testing.assert_array_equal(back.predict(x, None), model.predict(x, None))
    assert back.key == model.key and back.space.keys == space.keys and back.use_coefficients is False
    np.testing.assert_array_equal(back.space.jac, space.jac)
    assert back.space.control_summary() == space.control_summary()
    # the coefficient variant keeps its 52 extra inputs through the file too
    with_c = M.train(space, bank, {"use_coefficients": True, "hidden": 16})
    c = np.asarray(bank["coefficients"][:50], np.float32)
    back_c = M.ExprgenModel.load(with_c.save(tmp_path / "c.exprgen.npz"))
    assert back_c.use_coefficients and back_c.inputs(x, c).shape == (50, len(F.FEATURE_NAMES) + 52)
    np.testing.assert_array_equal(back_c.predict(x, c), with_c.predict(x, c))
    (tmp_path / "junk.npz").write_bytes(b"not a model")
    with pytest.raises(InputError):
        M.ExprgenModel.load(tmp_path / "junk.npz")
    with pytest.raises(InputError, match="mimic-exprgen-model"):
        M.ExprgenModel.load(_cmlp_file(tmp_path))


def _cmlp_file(tmp_path):
    """A valid npz of another format (must be refused as an ExprGen model)."""
    return M._atomic_npz(tmp_path / "other.npz", {"format": M.CMLP_FORMAT, "version": M.VERSION}, a=np.zeros(1))


def test_model_key_follows_the_library_and_the_settings(synth, bank):
    controls, library, space, model = synth
    key = M.model_key(space, bank, SETTINGS)
    assert model.key == key
    # the same library built again: the same key (deterministic)
    c2, l2 = make_library()
    assert M.model_key(M.character_space(l2, c2, bank), bank, SETTINGS) == key
    # another control geometry (a hash over the rig changes) / other settings: another key
    c3, l3 = make_library(gain=1.5)
    assert M.model_key(M.character_space(l3, c3, bank), bank, SETTINGS) != key
    assert M.model_key(space, bank, {**SETTINGS, "hidden": 33}) != key
    # without a stored character hash the key follows the library's values and landmarks
    c4, l4 = make_library(hashed=False)
    c5, l5 = make_library(hashed=False, gain=1.5)
    k4 = M.model_key(M.character_space(l4, c4, bank), bank, SETTINGS)
    assert k4 != M.model_key(M.character_space(l5, c5, bank), bank, SETTINGS)
    c6, l6 = make_library(hashed=False)
    assert k4 == M.model_key(M.character_space(l6, c6, bank), bank, SETTINGS)


@pytest.mark.parametrize("with_bank_poses", [False, True], ids=["library-pairs", "plus-primary-bank-poses"])
def test_cmlp_maps_to_the_same_expression_in_mirrored_control_order(synth, bank, with_bank_poses):
    _controls, _library, space_a, model = synth
    cb, lb = make_library(names=MIRRORED, obj="other", scale=0.6, gain=1.3)
    space_b = M.character_space(lb, cb, bank)
    # with the primary's model: also the poses it gives for each bank expression, paired with the
    # secondary's pose for that expression (what the network is fed at run time)
    cm = M.train_cmlp(space_a, space_b, bank, primary_model=model if with_bank_poses else None, fit_geometry=30.0)
    pairs = len(space_a.u) + len(space_b.u) + (len(bank["features"]) if with_bank_poses else 0)
    assert cm.net.hidden == learn.cmlp_hidden(4, 4) and cm.metrics["pairs"] == pairs
    u = np.zeros((4, 4), np.float32)
    for i, name in enumerate(("mouthOpen", "eyeCloseL", "browUpR")):
        u[i + 1, col(name)] = 1.0
    out = cm.predict_units(u)
    assert out.shape == (4, 4)
    # measured: neutral -> 0; each expression -> its control 0.90-0.98, every other control <= 0.043
    assert out[0].max() < 0.1, out[0]
    for i, name in enumerate(("mouthOpen", "eyeCloseL", "browUpR")):
        row = out[i + 1]
        j = col(name, MIRRORED)
        assert row[j] > 0.6, (name, row)
        assert np.delete(row, j).max() < 0.15, (name, row)
    assert out[:, col("nothing", MIRRORED)].max() < 0.05          # the inert secondary control is not driven
    assert cm.metrics["rms_units"] < 0.1


def test_character_space_refuses_controls_that_do_not_move_the_face(bank):
    still = {n: {} for n in ORDER}
    controls, library = make_library(effects=still)
    with pytest.raises(InputError, match="do not move the face"):
        M.character_space(library, controls, bank)


def test_check_library_refusals():
    controls, library = make_library(missing=("eye_inner_left", "chin"))
    character = Character("synth", list(controls))
    with pytest.raises(InputError) as err:
        EM._check_library(character, library)
    msg = str(err.value)
    # the face frame's points are essential, chin is not
    assert "eye_inner_left" in msg and "--landmarks synth=" in msg and "chin" not in msg
    # essential = what the features need: the frame and one primary signal; a face without a nose or a
    # mouth (the robot: brows and eyes) is accepted, a face with the frame only is not
    assert EM._check_library(character, make_library(missing=("chin",))[1]) == controls
    assert EM._check_library(character, make_library(missing=("nose_tip", "chin"))[1]) == controls
    no_mouth = ("nose_tip", "nostril_left", "nostril_right", "mouth_corner_left", "mouth_corner_right",
                "lip_upper", "lip_lower", "chin")
    assert EM._check_library(character, make_library(missing=no_mouth)[1]) == controls
    frame_only = set(F.LANDMARKS) - set(F.FRAME_POINTS)
    with pytest.raises(InputError, match="every primary signal") as err:
        EM._check_library(character, make_library(missing=tuple(frame_only))[1])
    assert "mouth_opening needs lip_lower, lip_upper" in str(err.value)
    with pytest.raises(InputError, match="pose library"):
        EM._check_library(character, None)
    with pytest.raises(InputError, match="stale.*synth:browUpR"):
        EM._check_library(Character("synth", [c for c in controls if c.name != "browUpR"]), library)


def test_face_without_a_mouth_trains_on_the_signals_it_has(bank):
    no_mouth = ("nose_tip", "nostril_left", "nostril_right", "mouth_corner_left", "mouth_corner_right",
                "lip_upper", "lip_lower", "chin")
    controls, library = make_library(missing=no_mouth)
    usable = F.measurable(library.landmark_ids)
    assert [n for n, u in zip(F.FEATURE_NAMES, usable) if u] == [
        "brow_height_left", "brow_height_right", "brow_inner_raise_left", "brow_inner_raise_right",
        "brow_inner_distance", "eyelid_opening_left", "eyelid_opening_right"]
    assert not F.measurable(set(F.LANDMARKS) - {"eye_inner_right"}).any()    # no frame, nothing
    space = M.character_space(library, controls, bank)
    assert not space.weight[~usable].any() and np.isfinite(space.scale).all() and np.isfinite(space.jac).all()
    model = M.train(space, bank, SETTINGS)
    assert "mouth_opening" not in model.metrics["features_used"]
    summary = space.control_summary()
    assert summary["synth:eyeCloseL"].startswith("eyelid_opening_left -")
    assert summary["synth:mouthOpen"] == "no measurable effect on the face features"   # its points are missing
    x = np.zeros((2, len(F.FEATURE_NAMES)), np.float32)
    x[1, F.F_INDEX["eyelid_opening_left"]] = -float(model.scale_h[F.F_INDEX["eyelid_opening_left"]])
    x[:, F.F_INDEX["mouth_opening"]] = 1.0                  # the human's mouth is ignored
    out = model.predict(x, None)
    j = [c.name for c in controls].index("eyeCloseL")
    assert out[1, j] > out[0, j] + 0.3 and out[:, [c.name for c in controls].index("mouthOpen")].max() < 0.05, out
    rep = EM.landmark_report(library)
    assert rep["landmarks_missing"] == [n for n in F.LANDMARKS if n in no_mouth]
    assert "mouth_opening" in rep["signals_unavailable"] and "cannot show" in rep["landmarks_note"]


def test_method_build_caches_the_model(bank, tmp_path):
    controls, library = make_library()
    character = Character("synth", list(controls))
    opts = {"use_coefficients": False, "hidden": 16}
    a = EM.ExprgenMethod.build(character, opts, library=library, cache_dir=tmp_path)
    b = EM.ExprgenMethod.build(character, opts, library=library, cache_dir=tmp_path)
    assert a.build_report["exprgen"]["cached"] is False and b.build_report["exprgen"]["cached"] is True
    assert a.build_report["exprgen"]["model"] == b.build_report["exprgen"]["model"]
    x = np.random.default_rng(1).normal(0, 0.05, (20, len(F.FEATURE_NAMES))).astype(np.float32)
    np.testing.assert_array_equal(a.model.predict(x, None), b.model.predict(x, None))
    c = EM.ExprgenMethod.build(character, {**opts, "retrain": True}, library=library, cache_dir=tmp_path)
    assert c.build_report["exprgen"]["cached"] is False
    with pytest.raises(InputError, match="primary"):
        EM.CmlpMethod.build(character, {}, library=library, cache_dir=tmp_path)


def test_a_lower_lip_that_no_control_moves_is_replaced_by_the_one_that_moves():
    """The automatic lower-lip point on a muzzle above the real mouth (the tiger's case): the vertex a
    single control moves down the most, near the mid-line below the nose, takes its place."""
    from mimic.addon.methods.exprgen import library as lib
    names = lib.LANDMARK_NAMES
    # region vertices: 0 nose tip, 1 corner L, 2 corner R, 3 muzzle (auto lip_lower), 4 jaw (real lip),
    # 5 the back of the mouth (behind: never a lip)
    p0 = np.array([[0, -0.1, 0.0], [0.03, -0.08, -0.03], [-0.03, -0.08, -0.03], [0, -0.1, -0.015],
                   [0, -0.1, -0.05], [0, 0.02, -0.04]], float)
    values = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], np.float32)     # neutral, control 0, control 1
    pos = np.stack([p0, p0 + [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, -0.001], [0, 0, -0.02], [0, 0, -0.05]], p0])
    ids = np.full(len(names), -1, np.int32)
    for n, v in (("nose_tip", 0), ("mouth_corner_left", 1), ("mouth_corner_right", 2), ("lip_lower", 3)):
        ids[names.index(n)] = v
    region = np.arange(6, dtype=np.int32) + 100                              # mesh vertex = 100 + column
    ids = np.where(ids >= 0, ids + 100, -1).astype(np.int32)
    out, note = lib.moving_lower_lip(ids, region, pos, values)
    assert out[names.index("lip_lower")] == 104 and "hardly moves" in note
    # a lower lip that moves with the mouth control is kept
    pos2 = pos.copy()
    pos2[1, 3, 2] = p0[3, 2] - 0.015
    kept, note2 = lib.moving_lower_lip(ids, region, pos2, values)
    assert kept[names.index("lip_lower")] == 103 and note2 is None


def test_brow_points_on_the_eyelid_or_still_are_replaced_by_the_brow():
    """The lapin's case: the automatic outer brow sits on the upper lid (the eye's closing control moves
    it with the lid) and the inner brow moves with nothing; the vertices above the eye that a brow
    control moves and the closing control leaves still take their places. Points that are fine stay."""
    from mimic.addon.methods.exprgen import library as lib
    names = lib.LANDMARK_NAMES
    # left eye (x > 0): 0 outer corner, 1 inner corner, 2 upper lid, 3 lower lid; 4 auto outer brow (on
    # the lid), 5 auto inner brow (still skin), 6 real brow (outer half), 7 real brow (inner half),
    # 8 a vertex above the eye that the closing control moves too (lid fold), 9 behind the face
    p0 = np.array([[0.05, -0.1, 0.0], [0.01, -0.1, 0.0], [0.03, -0.1, 0.006], [0.03, -0.1, -0.006],
                   [0.045, -0.1, 0.008], [0.015, -0.1, 0.02], [0.042, -0.1, 0.03], [0.02, -0.1, 0.03],
                   [0.03, -0.1, 0.012], [0.03, 0.05, 0.02]], float)
    values = np.array([[0, 0], [1, 0], [0, 1]], np.float32)            # neutral, close the eye, raise the brow
    close = np.zeros_like(p0)
    close[[2, 4, 8], 2] = [-0.01, -0.01, -0.008]
    raise_ = np.zeros_like(p0)
    raise_[[6, 7, 9], 2] = [0.006, 0.005, 0.02]
    pos = np.stack([p0, p0 + close, p0 + raise_])
    ids = np.full(len(names), -1, np.int32)
    for n, v in (("eye_outer_left", 0), ("eye_inner_left", 1), ("eyelid_upper_left", 2), ("eyelid_lower_left", 3),
                 ("brow_outer_left", 4), ("brow_inner_left", 5)):
        ids[names.index(n)] = v + 100
    region = np.arange(len(p0), dtype=np.int32) + 100
    out, notes = lib.check_brows(ids, region, pos, values)
    assert out[names.index("brow_outer_left")] == 106 and out[names.index("brow_inner_left")] == 107
    assert any("brow_outer_left" in n and "sits on the eyelid" in n for n in notes)
    assert any("brow_inner_left" in n and "hardly moves" in n for n in notes)
    # brow points that move with the brow control and not with the lid are kept
    ids2 = ids.copy()
    ids2[names.index("brow_outer_left")], ids2[names.index("brow_inner_left")] = 106, 107
    kept, notes2 = lib.check_brows(ids2, region, pos, values)
    assert (kept == ids2).all() and notes2 == []
    # no control closes the eye: nothing to tell the lid from the brow by, nothing changed
    pos3 = np.stack([p0, p0, p0 + raise_])
    same, notes3 = lib.check_brows(ids, region, pos3, values)
    assert (same == ids).all() and notes3 == []
