"""Face detection with BlazeFace: SSD anchors, box decoding and weighted non-maximum suppression.

Two detectors share this code: the short-range model (128 px input, faces filling much of the
frame) and the full-range sparse model (192 px, small or distant faces). The image is
letterboxed to a square before detection and results are mapped back to image pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .. import runtime


@dataclass(frozen=True)
class DetectorSpec:
    model: str
    size: int
    strides: tuple[int, ...]
    anchors_per_stride: tuple[int, ...]   # anchors per cell for each distinct stride, in order
    min_score: float = 0.5
    nms_iou: float = 0.3


SHORT_RANGE = DetectorSpec("face_detector", 128, (8, 16), (2, 6))
# 0.4, not 0.5: a box only becomes a face once the landmark model confirms it (hamilton's audience shot: a small
# face at the back scored 0.45 and was found 6 frames late at 0.5)
FULL_RANGE = DetectorSpec("face_detection_full_range_sparse", 192, (4,), (1,), min_score=0.4)


@dataclass
class Detection:
    box: np.ndarray        # (4,) x0, y0, x1, y1 in image pixels
    keypoints: np.ndarray  # (6, 2): right eye, left eye, nose tip, mouth centre, right ear, left ear
    score: float


def anchors(spec: DetectorSpec) -> np.ndarray:
    """(N, 2) anchor centres in [0, 1] (fixed anchor size 1, so only centres matter)."""
    out = []
    for stride, per_cell in zip(spec.strides, spec.anchors_per_stride):
        n = int(np.ceil(spec.size / stride))
        ys, xs = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        centres = np.stack([xs.ravel(), ys.ravel()], axis=1)
        out.append(np.repeat(centres, per_cell, axis=0))
    return np.concatenate(out).astype(np.float32)


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, float, float]:
    """Pad to a square (centred), resize to ``size``; return RGB float input and the mapping back."""
    h, w = image.shape[:2]
    side = max(h, w)
    scale = size / side
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
    canvas = np.zeros((size, size, 3), np.uint8)
    ox, oy = (size - nw) // 2, (size - nh) // 2
    canvas[oy:oy + nh, ox:ox + nw] = resized
    rgb = cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB).astype(np.float32) * (2.0 / 255.0) - 1.0
    return rgb[None], scale, ox, oy


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    x0 = np.maximum(box[0], boxes[:, 0])
    y0 = np.maximum(box[1], boxes[:, 1])
    x1 = np.minimum(box[2], boxes[:, 2])
    y1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(area + areas - inter, 1e-9)


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(_iou(np.asarray(a, np.float64), np.asarray(b, np.float64)[None])[0])


def weighted_nms(boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray, iou: float) -> list[Detection]:
    """MediaPipe-style weighted NMS: each cluster's box/keypoints are its score-weighted mean."""
    order = np.argsort(-scores)
    boxes, keypoints, scores = boxes[order], keypoints[order], scores[order]
    remaining = np.ones(len(scores), bool)
    out = []
    for i in range(len(scores)):
        if not remaining[i]:
            continue
        cluster = remaining & (_iou(boxes[i], boxes) >= iou)
        cluster[i] = True
        w = scores[cluster][:, None]
        box = (boxes[cluster] * w).sum(0) / w.sum()
        kps = (keypoints[cluster] * w[:, :, None]).sum(0) / w.sum()
        out.append(Detection(box, kps, float(scores[i])))
        remaining &= ~cluster
    return out


class FaceDetector:
    """Runs one BlazeFace model on whole images and returns faces in image pixels."""

    def __init__(self, spec: DetectorSpec = SHORT_RANGE, min_score: float | None = None):
        self.spec = spec
        self.min_score = spec.min_score if min_score is None else min_score
        self.model = runtime.load(spec.model)
        self.anchors = anchors(spec)

    def __call__(self, image: np.ndarray) -> list[Detection]:
        size = self.spec.size
        inp, scale, ox, oy = letterbox(image, size)
        raw, logits = self.model(inp)
        scores = 1.0 / (1.0 + np.exp(-np.clip(logits[0, :, 0].astype(np.float64), -100.0, 100.0)))
        keep = scores >= self.min_score
        if not keep.any():
            return []
        raw, scores, anc = raw[0, keep], scores[keep], self.anchors[keep] * size
        centre = raw[:, 0:2] + anc
        half = raw[:, 2:4] / 2
        boxes = np.concatenate([centre - half, centre + half], axis=1)
        kps = raw[:, 4:16].reshape(-1, 6, 2) + anc[:, None, :]
        # back to image pixels
        boxes = (boxes - [ox, oy, ox, oy]) / scale
        kps = (kps - [ox, oy]) / scale
        return weighted_nms(boxes.astype(np.float64), kps.astype(np.float64), scores, self.spec.nms_iou)
