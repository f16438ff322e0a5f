"""The 478-point face landmark model (with irises) run on a rotated face crop.

Input: a ``Roi`` on a BGR image. Output: 478 landmarks in image pixels (x, y, and z scaled like
x, smaller z nearer the camera) and the face-presence probability.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .. import runtime
from .roi import Roi

INPUT_SIZE = 256


@dataclass
class LandmarkResult:
    landmarks: np.ndarray  # (478, 3) float32 image space
    presence: float


class FaceLandmarker:
    def __init__(self):
        self.model = runtime.load("face_landmarks_detector")

    def __call__(self, image: np.ndarray, roi: Roi) -> LandmarkResult:
        crop = roi.crop(image, INPUT_SIZE)
        rgb = cv2.cvtColor(crop, cv2.COLOR_BGR2RGB).astype(np.float32) * (1.0 / 255.0)
        outputs = self.model(rgb[None])
        pts = outputs[0].reshape(-1, 3)
        presence = float(1.0 / (1.0 + np.exp(-float(outputs[1].ravel()[0]))))
        return LandmarkResult(roi.points_to_image(pts, INPUT_SIZE), presence)
