"""Extract MediaPipe's canonical face geometry from ``geometry_pipeline_metadata_landmarks.binarypb``.

The file is a serialized ``GeometryPipelineMetadata`` protobuf. We read its wire format directly
(no schema needed): field 1 is the canonical mesh, field 2 the Procrustes landmark basis
(landmark id, weight) pairs, field 3 the input source enum. The mesh whose ``vertex_buffer`` (field 3, packed floats) stores x, y, z, u, v per vertex
(centimetres, 468 vertices) and ``index_buffer`` (field 4, packed varints) the triangles.
The result is saved as ``models/face_geometry.npz`` for the run-time head-pose solver.
"""
from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, pos
        shift += 7


def _fields(buf: bytes):
    """Yield (field_number, wire_type, value) for one message; value is bytes for length-delimited."""
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos:pos + 8], pos + 8
        elif wire == 2:
            n, pos = _varint(buf, pos)
            value, pos = buf[pos:pos + n], pos + n
        elif wire == 5:
            value, pos = buf[pos:pos + 4], pos + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        yield field, wire, value


def _packed_varints(buf: bytes) -> list[int]:
    out, pos = [], 0
    while pos < len(buf):
        v, pos = _varint(buf, pos)
        out.append(v)
    return out


def parse(path: Path) -> dict[str, np.ndarray]:
    data = Path(path).read_bytes()
    basis_ids, basis_w, vertices, indices = [], [], [], []
    for field, wire, value in _fields(data):
        if field == 2 and wire == 2:
            ref = dict((f, v) for f, _, v in _fields(value))
            basis_ids.append(int(ref.get(1, 0)))
            basis_w.append(struct.unpack("<f", ref[2])[0] if 2 in ref else 0.0)
        elif field == 1 and wire == 2:
            for f, w, v in _fields(value):
                if f == 3 and w == 2:
                    vertices.extend(struct.unpack(f"<{len(v) // 4}f", v))
                elif f == 3 and w == 5:
                    vertices.append(struct.unpack("<f", v)[0])
                elif f == 4 and w == 2:
                    indices.extend(_packed_varints(v))
                elif f == 4 and w == 0:
                    indices.append(v)
    verts = np.asarray(vertices, np.float32).reshape(-1, 5)
    return {
        "canonical_vertices": verts[:, :3].copy(),
        "canonical_uv": verts[:, 3:].copy(),
        "triangles": np.asarray(indices, np.int32).reshape(-1, 3),
        "procrustes_ids": np.asarray(basis_ids, np.int32),
        "procrustes_weights": np.asarray(basis_w, np.float32),
    }


def build(src: Path, dest: Path) -> Path:
    tables = parse(src)
    if tables["canonical_vertices"].shape != (468, 3):
        raise SystemExit(f"unexpected canonical mesh shape {tables['canonical_vertices'].shape}")
    dest.parent.mkdir(parents=True, exist_ok=True)
    np.savez(dest, **tables)
    return dest


if __name__ == "__main__":
    t = parse(Path(sys.argv[1]))
    for k, v in t.items():
        print(k, v.shape, v.dtype, v[:3])
