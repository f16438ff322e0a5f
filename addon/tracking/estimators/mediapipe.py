"""The MediaPipe baseline estimator: the face-blendshapes model on 146 of the 478 landmarks.

Gives ``_neutral`` plus 51 ARKit scores; ``tongueOut`` is not produced (NaN, never 0).
"""
from __future__ import annotations

import numpy as np

from ... import runtime
from ...channels import ARKIT_52, INDEX
from . import Estimator, FaceObservation, register

# The model's inputs: these landmark indices, x/y in image pixels (MediaPipe's face_blendshapes graph).
LANDMARK_SUBSET = np.array([
    0, 1, 4, 5, 6, 7, 8, 10, 13, 14, 17, 21, 33, 37, 39, 40, 46, 52, 53, 54, 55, 58, 61, 63, 65, 66, 67, 70, 78,
    80, 81, 82, 84, 87, 88, 91, 93, 95, 103, 105, 107, 109, 127, 132, 133, 136, 144, 145, 146, 148, 149, 150, 152,
    153, 154, 155, 157, 158, 159, 160, 161, 162, 163, 168, 172, 173, 176, 178, 181, 185, 191, 195, 197, 234, 246,
    249, 251, 263, 267, 269, 270, 276, 282, 283, 284, 285, 288, 291, 293, 295, 296, 297, 300, 308, 310, 311, 312,
    314, 317, 318, 321, 323, 324, 332, 334, 336, 338, 356, 361, 362, 365, 373, 374, 375, 377, 378, 379, 380, 381,
    382, 384, 385, 386, 387, 388, 389, 390, 397, 398, 400, 402, 405, 409, 415, 454, 466, 468, 469, 470, 471, 472,
    473, 474, 475, 476, 477])
# The model's 52 outputs in order; output 0 is "_neutral".
OUTPUT_NAMES = (
    "_neutral", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff",
    "cheekSquintLeft", "cheekSquintRight", "eyeBlinkLeft", "eyeBlinkRight", "eyeLookDownLeft", "eyeLookDownRight",
    "eyeLookInLeft", "eyeLookInRight", "eyeLookOutLeft", "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight",
    "eyeSquintLeft", "eyeSquintRight", "eyeWideLeft", "eyeWideRight", "jawForward", "jawLeft", "jawOpen",
    "jawRight", "mouthClose", "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthFunnel", "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthPressLeft", "mouthPressRight",
    "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthSmileLeft", "mouthSmileRight", "mouthStretchLeft", "mouthStretchRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "noseSneerLeft", "noseSneerRight")
_SRC = np.array([i for i, n in enumerate(OUTPUT_NAMES) if n in INDEX])
_DST = np.array([INDEX[OUTPUT_NAMES[i]] for i in _SRC])


@register("mediapipe")
class MediaPipeBlendshapes(Estimator):
    name = "mediapipe"
    description = "MediaPipe face-blendshapes model (baseline; 51 ARKit channels, no tongueOut)"

    def __init__(self):
        self.model = runtime.load("face_blendshapes")
        self.produces = np.zeros(len(ARKIT_52), bool)
        self.produces[_DST] = True

    def estimate(self, face: FaceObservation) -> np.ndarray:
        pts = face.landmarks[LANDMARK_SUBSET, :2][None]
        scores = self.model(pts)[0].ravel()
        out = np.full(len(ARKIT_52), np.nan, np.float32)
        out[_DST] = scores[_SRC]
        return out
