"""How the project's tracker (MediaPipe landmarks + blendshapes baseline + pose.py) reads the ICT renders.

    python training/ict_baseline.py            # all collected splits

Reports the detection rate, the head-pose error of ``pose.head_pose`` against the ground truth,
the baseline's reading of neutral faces (grey and painted), and per ARKit channel: the mean
reading, the ground-truth mean and the correlation (train: across renders; val: over time
within each sequence, averaged over the sequences where the channel moves). Ground truth is the
ICT weights mapped to ARKit (``ict_model.ict_to_arkit``: the split browInnerUp/cheekPuff averaged).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()

from mimic.addon.channels import ARKIT_52  # noqa: E402
from training.correspondence import CACHE  # noqa: E402
from training.ict_model import ict_to_arkit  # noqa: E402


def _load(split: str) -> dict | None:
    path = CACHE / f"{split}.npz"
    if not path.exists():
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def pose_error(d: dict) -> np.ndarray:
    found = d["obs_found"].astype(bool)
    err = np.degrees(d["obs_rotation"][found] - d["rotation"][found])
    return np.abs(err)


def neutral_reading(d: dict, label: str, top: int = 10) -> None:
    found = d["obs_found"].astype(bool)
    c = d["obs_coefficients"][found]
    mean = np.nanmean(c, 0)
    order = np.argsort(-np.nan_to_num(mean))[:top]
    print(f"{label}: {found.sum()}/{len(found)} found; mean baseline reading on neutral faces (ground truth 0):")
    print("   " + ", ".join(f"{ARKIT_52[j]} {mean[j]:.2f}" for j in order))
    print(f"   channels > 0.1: {int((mean > 0.1).sum())}; mean over channels {np.nanmean(mean):.3f}")


def channel_table(d: dict, label: str, sequences: bool = False) -> dict:
    found = d["obs_found"].astype(bool)
    gt = ict_to_arkit(d["expression"][found])
    ob = d["obs_coefficients"][found]
    rows = {}
    for j, name in enumerate(ARKIT_52):
        g, o = gt[:, j], ob[:, j]
        if not np.isfinite(o).any() or not np.isfinite(g).any():
            continue
        if sequences:
            seq = d["sequence"][found]
            cs = []
            for s in np.unique(seq):
                m = seq == s
                if g[m].std() > 0.05 and np.nanstd(o[m]) > 1e-6:
                    cs.append(np.corrcoef(g[m], o[m])[0, 1])
            corr = float(np.mean(cs)) if cs else np.nan
            n_used = len(cs)
        else:
            corr = float(np.corrcoef(g, o)[0, 1]) if g.std() > 0 else np.nan
            n_used = int((g > 0.05).sum())
        rows[name] = (float(np.mean(g)), float(np.nanmean(o)), corr, n_used,
                      float(np.nanmean(o[g < 0.02])) if (g < 0.02).any() else np.nan)
    print(f"{label}: {found.sum()}/{len(found)} found. per channel: GT mean, baseline mean, "
          f"{'within-sequence corr (sequences used)' if sequences else 'corr (renders with GT > 0.05)'}, "
          f"baseline mean where GT < 0.02")
    for name, (gm, om, c, nu, off) in rows.items():
        print(f"   {name:20s} {gm:5.2f} {om:5.2f} {c:6.2f} ({nu:3d}) {off:5.2f}")
    cs = np.array([r[2] for r in rows.values()])
    print(f"   mean correlation over {np.isfinite(cs).sum()} channels: {np.nanmean(cs):.3f}")
    return rows


def main() -> None:
    for split in ("grey", "neutral", "train", "val"):
        d = _load(split)
        if d is None:
            print(f"{split}: not collected")
            continue
        e = pose_error(d)
        print(f"{split}: head pose |error| deg (yaw, pitch, roll): median {np.median(e, 0).round(2)}, "
              f"p90 {np.percentile(e, 90, axis=0).round(2)}")
        if split in ("grey", "neutral"):
            neutral_reading(d, split)
        elif split == "train":
            channel_table(d, split)
        else:
            channel_table(d, split, sequences=True)


if __name__ == "__main__":
    main()
