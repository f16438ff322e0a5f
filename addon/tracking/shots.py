"""Shot-cut detection on a frame stream, with one frame of look-ahead.

Each frame is reduced to a 64x36 thumbnail: its grey levels and an HSV colour histogram. A cut
before frame ``i`` is an isolated spike of change: the difference between frames ``i-1`` and
``i`` stands out against both neighbouring differences (``i-2 → i-1`` and ``i → i+1``), which
sustained motion (camera moves, motion blur, gestures) does not produce. Hard cuts pass on the
grey-level spike alone; softer cuts between similar framings need the colour spike too.
"""
from __future__ import annotations

from collections import deque

import cv2
import numpy as np

THUMB = (64, 36)


def thumbnail_features(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h, w = image.shape[:2]
    step = max(1, min(w // (THUMB[0] * 4), h // (THUMB[1] * 4)))
    small = cv2.resize(image[::step, ::step], THUMB, interpolation=cv2.INTER_AREA)
    grey = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY).astype(np.float32)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    hist = cv2.calcHist([hsv], [0, 1, 2], None, [8, 4, 4], [0, 180, 0, 256, 0, 256]).ravel()
    return grey, (hist / max(hist.sum(), 1.0)).astype(np.float32)


class ShotCutDetector:
    """Feed frames in order with ``push``; it returns the decision for the frame before (look-ahead 1).

    ``push(image)`` returns ``None`` for the first frame, else whether the *previous* pushed frame
    starts a new shot; ``flush()`` returns the decision for the last frame.
    """

    hard_grey = 15.0      # mean abs grey change (0..255) of a hard cut
    hard_spike = 2.0      # ... standing out by this factor from its neighbours
    soft_grey = 4.0
    soft_spike = 1.75
    soft_colour_spike = 1.5
    grey_eps, colour_eps = 0.5, 0.01

    def __init__(self):
        self._feats: deque = deque(maxlen=2)
        self._diffs: deque = deque(maxlen=3)   # (grey, colour) differences, newest last
        self._count = 0

    def _decide(self, prev, cur, nxt) -> bool:
        grey, colour = cur
        g_spike = grey / (max(prev[0], nxt[0]) + self.grey_eps)
        c_spike = colour / (max(prev[1], nxt[1]) + self.colour_eps)
        if grey >= self.hard_grey and g_spike >= self.hard_spike:
            return True
        return grey >= self.soft_grey and g_spike >= self.soft_spike and c_spike >= self.soft_colour_spike

    def push(self, image: np.ndarray) -> bool | None:
        feats = thumbnail_features(image)
        self._count += 1
        if self._feats:
            g0, h0 = self._feats[-1]
            diff = (float(np.abs(feats[0] - g0).mean()),
                    float(cv2.compareHist(h0, feats[1], cv2.HISTCMP_BHATTACHARYYA)))
        else:
            diff = (0.0, 0.0)
        self._feats.append(feats)
        self._diffs.append(diff)
        if self._count == 1:
            return None
        if self._count == 2:
            return False   # frame 0 never "starts a new shot"
        prev, cur, nxt = self._diffs
        return self._decide(prev, cur, nxt)

    def flush(self) -> bool:
        if self._count < 2:
            return False
        prev, cur = (self._diffs[-2], self._diffs[-1]) if len(self._diffs) >= 2 else ((0.0, 0.0), self._diffs[-1])
        return self._decide(prev, cur, (0.0, 0.0))
