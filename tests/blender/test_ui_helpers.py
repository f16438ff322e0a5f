"""bpy-free helpers of the sidebar: landmark preview drawing and clip frame ranges."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.retarget import cliprange
from mimic.addon.io import preview
from mimic.addon.errors import InputError
from mimic.addon.retarget.resample import to_scene_frames


def test_draw_landmarks_draws_a_copy_and_skips_missing_faces():
    image = np.zeros((60, 80, 3), np.uint8)
    pts = np.array([[10.0, 20.0, 0.0], [np.nan, np.nan, np.nan], [70.0, 50.0, 1.0]])
    out = preview.draw_landmarks(image, pts, [5, 5, 75, 55])
    assert out is not image and image.max() == 0                     # the input is untouched
    assert tuple(out[20, 10]) == preview.LANDMARK_COLOR and tuple(out[50, 70]) == preview.LANDMARK_COLOR
    assert np.abs(out[5, 40].astype(int) - preview.BOX_COLOR).max() < 40   # top edge of the box (anti-aliased)
    assert out[30, 40].max() == 0                                      # inside the box: untouched
    empty = preview.draw_landmarks(image, np.full((478, 3), np.nan), np.full(4, np.nan))
    assert empty.max() == 0                                           # no face: nothing drawn
    assert preview.draw_landmarks(image, np.zeros((0, 3)), None).max() == 0


def test_rgba_pixels_are_float_rgba_bottom_row_first():
    image = np.zeros((2, 3, 3), np.uint8)
    image[0, 0] = (255, 0, 0)                                          # BGR blue, top-left
    px = preview.to_rgba_pixels(image).reshape(2, 3, 4)
    assert px.dtype == np.float32
    assert px[1, 0].tolist() == [0.0, 0.0, 1.0, 1.0] and px[0, 0].tolist() == [0.0, 0.0, 0.0, 1.0]


def test_read_frame_from_an_image_folder(tmp_path):
    cv2 = pytest.importorskip("cv2")
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((4, 5, 3), 10 * i, np.uint8))
    assert preview.read_frame(tmp_path, 2)[0, 0, 0] == 20
    with pytest.raises(InputError, match="outside"):
        preview.read_frame(tmp_path, 3)
    with pytest.raises(InputError, match="not found"):
        preview.read_frame(tmp_path / "nope", 0)


def test_range_lands_on_the_scene_start_plus_offset():
    times = np.arange(30) / 30.0
    assert cliprange.resolve(30) == (0, 29) and cliprange.resolve(30, 5, 100) == (5, 29)
    with pytest.raises(InputError, match="before"):
        cliprange.resolve(30, 10, 4)
    with pytest.raises(InputError, match="outside"):
        cliprange.resolve(30, 30, -1)
    offset = cliprange.retarget_offset(times, 10, 30.0, 3)
    frames, values = to_scene_frames(times, np.arange(30.0), 30.0, offset, start_frame=1)
    first, last = cliprange.scene_window(times, 10, 14, 30.0, 1, 3)
    keep = (frames >= first) & (frames <= last)
    assert frames[keep].tolist() == [4, 5, 6, 7, 8] and values[keep].tolist() == [10, 11, 12, 13, 14]
    assert cliprange.clip_frame(times, 6, 30.0, 1, 3, range_start=10) == 12
    assert cliprange.clip_frame(times, 1, 30.0, 1, 0) == 0 and cliprange.clip_frame(times, 0, 30.0, 1, 0) is None
    assert cliprange.clip_frame(times, 30, 30.0, 1, 0) == 29 and cliprange.clip_frame(times, 31, 30.0, 1, 0) is None
