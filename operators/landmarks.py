"""Character landmarks kept on the object (bpy layer): the custom property ``mimic_landmarks``.

The property holds a character landmark file's JSON (``{"format": "mimic-character-landmarks",
"version": 1, "vertices": {NAME: VERTEX_INDEX}}``, ``addon/methods/exprgen/library.py``) plus
what the sidebar shows: ``"source"`` ("auto", "file" or "manual"), ``"confidence"`` {name: [0, 1]}
of automatically found points and ``"manual"`` (the names set by hand). When it is there,
``api.build_method`` / ``api.pose_library`` use its vertices instead of finding them again.

``find`` (auto, from a front render), ``load_file`` / ``save_file``, ``set_point`` (one name onto
one vertex), ``selected_vertex`` (the vertex selected in Edit Mode) and the marker empties
(``show_markers`` / ``remove_markers``: an empty vertex-parented to each landmark vertex, in a
collection of its own) are what the sidebar's operators call.
"""
from __future__ import annotations

import json
from pathlib import Path

import bpy

from ..addon.errors import InputError
from ..addon.methods.exprgen import library as lib

PROPERTY = "mimic_landmarks"
LOW_CONFIDENCE = 0.5          # below this, a found point is shown as unreliable (as the method reports)
MARKER_TAG = "mimic_landmark_marker"


def _mesh(obj):
    if obj is None:
        raise InputError("no object given")
    if obj.type != "MESH":
        raise InputError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh: landmarks are mesh vertices")
    return obj


def stored(obj) -> dict | None:
    """The landmark record on ``obj`` ({"vertices", "confidence", "manual", "source", ...}) or None.
    A property that is not a valid record raises ``InputError`` naming the object."""
    raw = obj.get(PROPERTY) if obj is not None else None
    if raw is None:
        return None
    try:
        data = json.loads(raw if isinstance(raw, str) else str(raw))
    except (TypeError, ValueError) as exc:
        raise InputError(f"'{obj.name}': the custom property {PROPERTY} is not landmark JSON ({exc}); "
                         f"delete it or find the landmarks again") from None
    if not isinstance(data, dict) or data.get("format") != lib.LANDMARKS_FORMAT:
        raise InputError(f"'{obj.name}': the custom property {PROPERTY} is not a character landmark record "
                         f"(expected \"format\": \"{lib.LANDMARKS_FORMAT}\")")
    data["vertices"] = lib.validate_landmarks(data.get("vertices") or {}, len(obj.data.vertices),
                                              f"'{obj.name}' {PROPERTY}")
    data.setdefault("confidence", {})
    data.setdefault("manual", [])
    data.setdefault("source", "manual")
    return data


def stored_vertices(obj) -> dict[str, int] | None:
    """{name: vertex} stored on ``obj`` (None when there is no record or it is empty)."""
    if obj is None or obj.type != "MESH":
        return None
    data = stored(obj)
    return dict(data["vertices"]) if data and data["vertices"] else None


def store(obj, vertices: dict, source: str = "manual", confidence: dict | None = None,
          manual=(), path: str | None = None) -> dict:
    """Write the record (vertices checked against the mesh first: nothing is written on bad input)."""
    _mesh(obj)
    vertices = lib.validate_landmarks(dict(vertices), len(obj.data.vertices), f"'{obj.name}' landmarks")
    record = {"format": lib.LANDMARKS_FORMAT, "version": lib.LANDMARKS_VERSION, "source": source,
              "vertices": {n: vertices[n] for n in lib.LANDMARK_NAMES if n in vertices},
              "confidence": {n: round(float(c), 3) for n, c in (confidence or {}).items() if n in vertices},
              "manual": [n for n in lib.LANDMARK_NAMES if n in set(manual) and n in vertices]}
    if path:
        record["file"] = str(path)
    obj[PROPERTY] = json.dumps(record)
    return record


def clear(obj) -> bool:
    """Remove the record (back to automatic landmarks); True if there was one."""
    if obj is not None and PROPERTY in obj.keys():
        del obj[PROPERTY]
        return True
    return False


def find(obj, keep: bool = True):
    """Find the landmarks on a front render (``character_analysis.auto_landmarks``) and, with
    ``keep``, store them with their confidences. Returns the ``AutoLandmarks``."""
    from .character_analysis import auto_landmarks
    found = auto_landmarks(_mesh(obj))
    if keep:
        store(obj, found.vertices, source="auto", confidence=found.confidence)
    return found


def set_point(obj, name: str, vertex: int) -> dict:
    """Put landmark ``name`` on ``vertex`` (the others kept; a point set by hand has confidence 1)."""
    _mesh(obj)
    if name not in lib.LANDMARK_NAMES:
        raise InputError(f"unknown landmark name '{name}' (known: {', '.join(lib.LANDMARK_NAMES)})")
    data = stored(obj) or {"vertices": {}, "confidence": {}, "manual": [], "source": "manual"}
    vertices = dict(data["vertices"], **{name: int(vertex)})
    confidence = {n: c for n, c in data["confidence"].items() if n != name}
    manual = set(data["manual"]) | {name}
    source = data["source"] if data["vertices"] else "manual"
    return store(obj, vertices, source=source, confidence=confidence, manual=manual, path=data.get("file"))


def load_file(obj, path) -> dict:
    """Read a landmark file (checked against ``obj``'s mesh) into the record."""
    _mesh(obj)
    vertices = lib.load_landmarks(path, len(obj.data.vertices))
    return store(obj, vertices, source="file", path=str(path))


def save_file(obj, path) -> Path:
    """Write the stored landmarks as a landmark file."""
    data = stored(_mesh(obj))
    if not data or not data["vertices"]:
        raise InputError(f"'{obj.name}' has no landmarks to save: find or set them first")
    return lib.save_landmarks(path, data["vertices"], len(obj.data.vertices))


def status(obj, library=None) -> list[tuple[str, int | None, float | None, str]]:
    """Per landmark name: (name, vertex or None, confidence or None, how: "manual"/"file"/"auto"/
    "library"/"missing"), from the object's record, else from a pose ``library``'s landmarks."""
    data = stored(obj) if obj is not None and obj.type == "MESH" else None
    rows = []
    for j, name in enumerate(lib.LANDMARK_NAMES):
        if data is not None and name in data["vertices"]:
            how = "manual" if name in data["manual"] else data["source"]
            conf = 1.0 if how in ("manual", "file") else data["confidence"].get(name)
            rows.append((name, data["vertices"][name], conf, how))
        elif data is None and library is not None and int(library.landmark_ids[j]) >= 0:
            rows.append((name, int(library.landmark_ids[j]), float(library.landmark_confidence[j]), "library"))
        else:
            rows.append((name, None, None, "missing"))
    return rows


def unreliable(rows) -> list[str]:
    """Names of ``status`` rows that are missing or found with confidence below ``LOW_CONFIDENCE``."""
    return [n for n, v, c, how in rows if v is None or (c is not None and c < LOW_CONFIDENCE)]


def selected_vertex(obj) -> int:
    """The vertex selected in Edit Mode on ``obj`` (the active one when several are selected)."""
    import bmesh
    _mesh(obj)
    if obj.mode != "EDIT":
        raise InputError(f"select one vertex of '{obj.name}' in Edit Mode first")
    bm = bmesh.from_edit_mesh(obj.data)
    active = bm.select_history.active
    if isinstance(active, bmesh.types.BMVert) and active.select:
        return active.index
    picked = [v.index for v in bm.verts if v.select]
    if len(picked) != 1:
        raise InputError(f"select exactly one vertex of '{obj.name}' in Edit Mode ({len(picked)} selected)")
    return picked[0]


# ---- markers ------------------------------------------------------------------------------------

def _marker_collection_name(obj) -> str:
    return f"Mimic Landmarks {obj.name}"


def markers(obj) -> list:
    """The marker empties of ``obj`` (made by ``show_markers``)."""
    return [o for o in bpy.data.objects if o.get(MARKER_TAG) == obj.name]


def show_markers(obj, library=None) -> list:
    """An empty at each landmark vertex (vertex-parented, so it follows the mesh), named after the
    point, in the collection "Mimic Landmarks <object>"; unreliable points get a cube, others a
    sphere. Replaces earlier markers. Returns the empties."""
    _mesh(obj)
    rows = [r for r in status(obj, library) if r[1] is not None]
    if not rows:
        raise InputError(f"'{obj.name}' has no landmarks yet: find or set them first")
    remove_markers(obj)
    name = _marker_collection_name(obj)
    coll = bpy.data.collections.get(name) or bpy.data.collections.new(name)
    if coll.name not in bpy.context.scene.collection.children:
        bpy.context.scene.collection.children.link(coll)
    dims = max(obj.dimensions) / max(max(obj.scale), 1e-9) if max(obj.dimensions) > 0 else 1.0
    weak = set(unreliable(rows))
    made = []
    for lname, vertex, conf, _how in rows:
        empty = bpy.data.objects.new(f"{obj.name} {lname}", None)
        empty.empty_display_type = "CUBE" if lname in weak else "SPHERE"
        empty.empty_display_size = 0.012 * dims
        empty.show_name = lname in weak
        empty.show_in_front = True
        empty.parent = obj
        empty.parent_type = "VERTEX"
        empty.parent_vertices = (vertex, 0, 0)
        empty[MARKER_TAG] = obj.name
        empty["mimic_landmark"] = lname
        coll.objects.link(empty)
        made.append(empty)
    return made


def remove_markers(obj) -> int:
    """Delete the marker empties of ``obj`` (and their collection once empty); how many."""
    gone = markers(obj)
    for o in gone:
        bpy.data.objects.remove(o, do_unlink=True)
    coll = bpy.data.collections.get(_marker_collection_name(obj))
    if coll is not None and not coll.objects and not coll.children:
        bpy.data.collections.remove(coll)
    return len(gone)
