"""Position-map benchmark (``python cli.py bench-posmap``): the issue-10 round-trip gate on every shared
character. Per character: vertices, UV islands, charts and how overlaps / UDIM tiles / missing UVs were
handled, the round trip mesh → map → mesh of the neutral and of every shape key alone at full strength
(max and mean vertex error as a percentage of the bounding-box diagonal) for the default displacement
map, the same for a position map (the surface's position, uniform texel density) for reference, and
the seconds the layout and codec took. Written to docs/benchmarks.md between ``<!-- posmap -->``
markers; ``--picture`` also renders one character's maps to docs/img/.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..methods.cyclegan import posmap as P
from .benchmark import write_section

GATE_MAX, GATE_MEAN = 0.01, 0.002       # issue 10: of the bounding-box diagonal, at 128 px


def measure(blend: Path, target: str, size: int) -> dict:
    """Open ``blend`` and measure ``target``'s position maps (bpy needed)."""
    import bpy

    from ...operators import posmap_io
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.data.objects[target]
    mesh = posmap_io.neutral_arrays(obj)
    names, poses = posmap_io.shape_key_poses(obj)
    t0 = time.perf_counter()
    codec = P.PositionMap(mesh, size, poses=poses if len(poses) else None)
    seconds = time.perf_counter() - t0
    errs = np.stack([codec.vertex_errors(p) for p in [mesh.positions, *poses]])
    t1 = time.perf_counter()
    flat = P.PositionMap(mesh, size, values="position")
    flat_seconds = time.perf_counter() - t1
    perrs = np.stack([flat.vertex_errors(p) for p in [mesh.positions, *poses]])
    rep = codec.report()
    worst = int(errs.max(axis=1).argmax())
    return {"character": blend.stem, "object": target, "vertices": len(mesh.positions),
            "triangles": len(mesh.triangles), "has_uv": mesh.corner_uv is not None, "shape_keys": len(names),
            "layout": rep["layout"], "islands": rep["islands"], "charts": rep["charts"],
            "overlapping_pairs": rep["overlapping_pairs"], "notes": rep["notes"],
            "coverage": rep["coverage"], "seconds": seconds,
            "neutral_max": float(errs[0].max()), "neutral_mean": float(errs[0].mean()),
            "max": float(errs.max()), "mean": float(errs.mean()),
            "worst_shape": "neutral" if worst == 0 else names[worst - 1],
            "position_max": float(perrs.max()), "position_mean": float(perrs.mean()),
            "position_seconds": flat_seconds,
            "_codec": codec, "_mesh": mesh, "_poses": (names, poses)}


def _handling(r: dict) -> str:
    if not r["has_uv"]:
        return f"no UVs: box projection, {r['charts']} charts"
    why = []
    for note in r["notes"]:
        if "UDIM" in note:
            why.append(note.split("(")[1].rstrip(")"))
        elif "overlapping" in note:
            why.append(f"{r['overlapping_pairs']} overlapping pairs")
        elif "closer than" in note:
            why.append(note.split(" of islands")[0].replace("pairs", "pairs closer than the gutter"))
    return (", ".join(why) or "used as is") + f" → {r['charts']} charts re-packed"


def report(rows: list[dict], size: int) -> str:
    ok = all(r["max"] <= GATE_MAX and r["mean"] <= GATE_MEAN for r in rows)
    lines = ["<!-- posmap -->", "## Position maps (issue 10)", "",
             f"`python cli.py bench-posmap`: every shared character's mesh → {size} px UV position map → mesh "
             "(`addon/methods/cyclegan/posmap.py`, docs/position-maps.md). Shapes: the neutral and every shape key "
             "alone at full strength, evaluated through the depsgraph. Error: distance of each vertex from where it "
             "was, as a percentage of the neutral's bounding-box diagonal; max over all vertices of all shapes, mean "
             "over them. *Displacement* is the map the method uses (texels hold the displacement from the neutral, "
             "layout fitted to the shape keys; the neutral comes back exactly); *position* (texels hold the position, "
             "every part of the surface at one density) is listed for reference. Gate (issue 10): max ≤ 1 %, mean "
             f"≤ 0.2 % at 128 px, on the displacement map. Seconds: layout and codec, on this machine.", "",
             "| character | vertices | UV islands | overlaps / layout | texels inside | displacement max | mean | "
             "worst shape | position max | mean | seconds | gate |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        gate = "met" if r["max"] <= GATE_MAX and r["mean"] <= GATE_MEAN else "**not met**"
        lines.append(f"| {r['character']} | {r['vertices']} | {r['islands'] if r['has_uv'] else '— (no UV layer)'} | "
                     f"{_handling(r)} | {r['coverage'] * 100:.0f} % | {r['max'] * 100:.3f} % | {r['mean'] * 100:.4f} % | "
                     f"{r['worst_shape']} | {r['position_max'] * 100:.2f} % | {r['position_mean'] * 100:.3f} % | "
                     f"{r['seconds']:.1f} | {gate} |")
    lines += ["", f"Gate on every character: {'met' if ok else '**not met**'}."]
    return "\n".join(lines) + "\n<!-- /posmap -->\n"


def picture(r: dict, path: Path, pose_name: str | None = None) -> Path:
    """A strip of three 256 px panels: the neutral as a position map (xyz → RGB), a shape key's
    displacement map (scaled to its largest value; grey = no motion), and the charts (texels
    inside the mesh bright). Derived from a shared character; written atomically."""
    import cv2

    from ..io import atomic
    codec, mesh = r["_codec"], r["_mesh"]
    names, poses = r["_poses"]
    s = codec.size
    pos = P.PositionMap(mesh, s, values="position", layout=codec.layout).encode(mesh.positions)
    a = np.clip(pos + 0.5, 0, 1)
    k = names.index(pose_name) if pose_name in names else int(np.argmax([np.abs(p - mesh.positions).max() for p in poses]))
    d = codec.encode(poses[k]) if len(poses) else np.zeros_like(pos)
    b = np.clip(0.5 + 0.5 * d / max(float(np.abs(d).max()), 1e-12), 0, 1)
    chart = codec.layout.chart[np.maximum(codec._texel_owner, 0)].reshape(s, s)
    rng = np.random.default_rng(0)
    colours = rng.uniform(0.35, 1.0, (int(chart.max()) + 1, 3))
    c = colours[chart] * np.where(codec.mask, 1.0, 0.35)[..., None]
    panels = [cv2.resize((np.clip(x, 0, 1) * 255).astype(np.uint8), (256, 256), interpolation=cv2.INTER_NEAREST)
              for x in (a, b, c)]
    gap = np.full((256, 6, 3), 255, np.uint8)
    img = np.concatenate([panels[0], gap, panels[1], gap, panels[2]], axis=1)[..., ::-1]   # RGB → BGR
    ok, data = cv2.imencode(".png", img)
    atomic.write_bytes(path, data.tobytes())
    return path


def main(args) -> int:
    folder = Path(args.characters)
    info = json.loads((folder / "characters.json").read_text())["characters"]
    rows = []
    for name, entry in info.items():
        print(f"{name} ...", file=sys.stderr)
        rows.append(measure(folder / entry["file"], entry["mesh_object"], args.size))
        r = rows[-1]
        print(f"  {r['layout']}, {r['charts']} charts: max {r['max'] * 100:.3f}% mean {r['mean'] * 100:.4f}% "
              f"({r['seconds']:.1f} s)", file=sys.stderr)
    section = report(rows, args.size)
    print(section)
    write_section(Path(args.write), section, tag="posmap")
    print(f"wrote {args.write}", file=sys.stderr)
    if getattr(args, "picture", None):
        pick = next((r for r in rows if r["character"] == args.picture), None)
        if pick is not None:
            out = picture(pick, Path(args.picture_out), "mouthOpen")
            print(f"wrote {out}", file=sys.stderr)
    if not all(r["max"] <= GATE_MAX and r["mean"] <= GATE_MEAN for r in rows):
        print("warning: the position-map gate (issue 10) is not met on every character", file=sys.stderr)
    return 0
