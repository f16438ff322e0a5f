"""Tests for addon/io/video.py: streaming frame sources, prefetching, errors, constant memory."""
from __future__ import annotations

import gc
import threading
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

from support import MEDIA, need

from mimic.addon import errors
from mimic.addon.io import video

InputError = errors.InputError
OutputError = errors.OutputError


def media(name: str) -> Path:
    """Path of a shared test clip; skip when the shared media is absent (fail on CI)."""
    return need(MEDIA / name, "shared test media")


def prefetch_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate()
            if t.name == video._PREFETCH_THREAD_NAME and t.is_alive()]


def make_frame(i: int, w: int = 160, h: int = 120) -> np.ndarray:
    """A frame with its number drawn and a circle that moves with i."""
    img = np.full((h, w, 3), 30, np.uint8)
    cx = int(20 + (i * 7) % (w - 40))
    cv2.circle(img, (cx, h // 2), 15, (0, 200, 255), -1)
    cv2.putText(img, str(i), (5, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
    return img


def solid(i: int, w: int = 32, h: int = 24) -> np.ndarray:
    """A lossless-identifiable frame: every pixel = (i, 2i, 3i) mod 256."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (i % 256, (2 * i) % 256, (3 * i) % 256)
    return img


@pytest.fixture(scope="module")
def clip40(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("clip") / "clip40.mp4"
    assert video.write_video(path, (make_frame(i) for i in range(40)), fps=20) == 40
    return path


@pytest.fixture()
def sequence(tmp_path) -> Path:
    """frame1.png .. frame12.png (unpadded, so lexical order would be wrong) plus noise."""
    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(1, 13):
        assert cv2.imwrite(str(folder / f"frame{i}.png"), solid(i))
    (folder / "notes.txt").write_text("not an image")
    (folder / "._frame3.png").write_bytes(b"macOS resource fork, not an image")
    (folder / "sub").mkdir()
    return folder


# -- image sequences and single images ------------------------------------------------------

def test_natural_sort_key():
    names = ["frame10.png", "frame2.png", "frame1.png", "Frame3.png", "frame02.png"]
    assert sorted(names, key=video.natural_sort_key) == [
        "frame1.png", "frame2.png", "frame02.png", "Frame3.png", "frame10.png"]


def test_image_folder_natural_order(sequence):
    src = video.open_source(sequence)
    assert src.kind == "images"
    assert (src.width, src.height) == (32, 24)
    assert src.fps == 30.0
    assert src.declared_frame_count == 12
    assert src.decoded_frame_count is None
    assert [f.name for f in src.files] == [f"frame{i}.png" for i in range(1, 13)]
    frames = list(src)
    assert [f.index for f in frames] == list(range(12))
    assert [int(f.image[0, 0, 0]) for f in frames] == list(range(1, 13))
    assert all(f.image.shape == (24, 32, 3) and f.image.dtype == np.uint8 for f in frames)
    assert [f.time for f in frames] == pytest.approx([i / 30 for i in range(12)])
    assert src.decoded_frame_count == 12


def test_image_folder_fps_recorded(sequence):
    src = video.open_source(sequence, fps=24)
    assert src.fps == 24.0
    assert [f.time for f in src][-1] == pytest.approx(11 / 24)


def test_single_image(tmp_path):
    path = tmp_path / "still.jpg"
    assert cv2.imwrite(str(path), make_frame(3))
    src = video.open_source(path)
    assert (src.kind, src.width, src.height, src.declared_frame_count) == ("image", 160, 120, 1)
    frames = list(src)
    assert len(frames) == 1 and frames[0].index == 0 and frames[0].time == 0.0
    assert frames[0].image.shape == (120, 160, 3)
    assert src.decoded_frame_count == 1


def test_grey_and_alpha_images_become_bgr(tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    cv2.imwrite(str(folder / "a1.png"), np.full((24, 32), 77, np.uint8))
    cv2.imwrite(str(folder / "a2.png"), np.full((24, 32, 4), 99, np.uint8))
    frames = list(video.open_source(folder))
    assert [f.image.shape for f in frames] == [(24, 32, 3), (24, 32, 3)]


# -- videos ---------------------------------------------------------------------------------

def test_video_counts_and_timestamps(clip40):
    src = video.open_source(clip40)
    assert src.kind == "video"
    assert src.fps == pytest.approx(20.0)
    assert (src.width, src.height) == (160, 120)
    assert src.declared_frame_count == 40
    assert src.decoded_frame_count is None
    frames = list(src)
    assert len(frames) == 40 and src.decoded_frame_count == 40
    assert [f.index for f in frames] == list(range(40))
    times = np.array([f.time for f in frames])
    assert times[0] == 0.0
    assert np.all(np.diff(times) > 0)
    np.testing.assert_allclose(times, np.arange(40) / 20.0, atol=1e-3)
    # re-iterable: a second pass gives the same frames
    again = list(src)
    assert len(again) == 40
    assert all(np.array_equal(a.image, b.image) for a, b in zip(frames, again))


def test_video_explicit_fps_sets_timing(clip40):
    src = video.open_source(clip40, fps=50)
    assert src.fps == 50.0 and src.container_fps == pytest.approx(20.0)
    times = [f.time for f in src]
    assert times == pytest.approx([i / 50 for i in range(40)])


def test_decode_threads_give_identical_frames(clip40):
    one = list(video.open_source(clip40, decode_threads=1))
    default = list(video.open_source(clip40))
    assert len(one) == len(default) == 40
    assert all(np.array_equal(a.image, b.image) for a, b in zip(one, default))


def test_count_frames_and_probe(clip40):
    src = video.open_source(clip40)
    assert src.count_frames() == 40
    assert src.decoded_frame_count == 40
    info = video.probe(clip40)
    assert info["kind"] == "video" and info["declared_frame_count"] == 40
    assert info["decoded_frame_count"] == 40 and (info["width"], info["height"]) == (160, 120)
    assert info["fps"] == pytest.approx(20.0)


# -- prefetch -------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["video", "images"])
def test_prefetch_yields_identical_frames(kind, clip40, sequence):
    path = clip40 if kind == "video" else sequence
    src = video.open_source(path)
    plain = list(src.iter_frames())
    fetched = list(src.iter_frames(prefetch=4))
    assert len(fetched) == len(plain) > 0
    for a, b in zip(plain, fetched):
        assert (a.index, a.time) == (b.index, b.time)
        assert np.array_equal(a.image, b.image)
    ctor = list(video.open_source(path, prefetch=2))
    assert [f.index for f in ctor] == [f.index for f in plain]
    assert not prefetch_threads()


def test_prefetch_early_break_does_not_hang(clip40):
    src = video.open_source(clip40)
    for frame in src.iter_frames(prefetch=2):
        if frame.index == 2:
            break
    gc.collect()
    assert not prefetch_threads()
    assert src.decoded_frame_count is None  # no full pass ended

    it = src.iter_frames(prefetch=3)
    next(it)
    it.close()
    assert not prefetch_threads()

    with pytest.raises(ZeroDivisionError):
        for frame in src.iter_frames(prefetch=2):
            if frame.index == 5:
                1 / 0
    assert not prefetch_threads()


def test_prefetch_propagates_decode_errors(sequence):
    src = video.open_source(sequence)
    (sequence / "frame6.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated garbage")
    got = []
    with pytest.raises(InputError, match="frame6.png"):
        for frame in src.iter_frames(prefetch=2):
            got.append(frame.index)
    assert got == [0, 1, 2, 3, 4]
    assert not prefetch_threads()


# -- errors ---------------------------------------------------------------------------------

def test_missing_path(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        video.open_source(tmp_path / "nope.mp4")


@pytest.mark.parametrize("name", ["notes.mp4", "notes.txt", "noext"])
def test_text_file_is_not_media(tmp_path, name):
    path = tmp_path / name
    path.write_text("hello, this is not a video\n" * 20)
    with pytest.raises(InputError, match="not a video or image") as info:
        video.open_source(path)
    assert name in str(info.value) and "\n" not in str(info.value)


def test_corrupt_single_image(tmp_path):
    path = tmp_path / "broken.png"
    path.write_bytes(b"not really a png")
    with pytest.raises(InputError, match="broken.png"):
        video.open_source(path)


def test_video_without_decodable_frames(tmp_path):
    good = tmp_path / "good.avi"
    video.write_video(good, (solid(i * 40, 64, 48) for i in range(5)), fps=10, fourcc="MJPG")
    data = bytearray(good.read_bytes())
    start = 0
    while (start := data.find(b"\xff\xd8", start)) >= 0:  # wipe every JPEG payload
        data[start:start + 200] = bytes(200)
        start += 200
    bad = tmp_path / "nothing.avi"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="no decodable frames") as info:
        video.open_source(bad)
    assert "nothing.avi" in str(info.value)


def test_empty_folder(tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    with pytest.raises(InputError, match="is empty"):
        video.open_source(folder)
    (folder / "readme.txt").write_text("x")
    with pytest.raises(InputError, match="no image files"):
        video.open_source(folder)


def test_corrupt_image_inside_sequence(sequence):
    (sequence / "frame4.png").write_bytes(b"garbage")
    src = video.open_source(sequence)  # the first image is fine, so opening works
    with pytest.raises(InputError, match="frame4.png"):
        list(src)
    (sequence / "frame1.png").write_bytes(b"garbage")
    with pytest.raises(InputError, match="frame1.png"):
        video.open_source(sequence)


@pytest.mark.parametrize("fps", [0, -5, float("nan"), "fast"])
def test_bad_fps(clip40, fps):
    with pytest.raises(InputError, match="Frame rate"):
        video.open_source(clip40, fps=fps)


def test_write_video_errors(tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        video.write_video(tmp_path / "no" / "such" / "dir.mp4", [solid(0)], fps=10)
    with pytest.raises(OutputError, match="no frames"):
        video.write_video(tmp_path / "empty.mp4", [], fps=10)
    with pytest.raises(ValueError):
        video.write_video(tmp_path / "mixed.mp4", [solid(0), solid(1, 16, 16)], fps=10)


# -- real media -----------------------------------------------------------------------------

def test_obama_edit_list():
    src = video.open_source(media("obama.mp4"))
    assert src.fps == pytest.approx(25.0)
    assert (src.width, src.height) == (1280, 720)
    assert src.declared_frame_count == 158  # raw samples; the edit list presents 55
    times = [f.time for f in src]
    assert src.decoded_frame_count == 55 == len(times)
    assert times[0] == 0.0
    np.testing.assert_allclose(times, np.arange(55) / 25.0, atol=1e-6)
    assert video.open_source(media("obama.mp4")).count_frames() == 55


def test_short_hamilton_clip():
    src = video.open_source(media("short_hamilton_clip.mp4"))
    assert src.fps == pytest.approx(29.97)
    assert (src.width, src.height) == (640, 360)
    n = sum(1 for _ in src.iter_frames(prefetch=4))
    assert n == 275 == src.decoded_frame_count == src.declared_frame_count


# -- memory ---------------------------------------------------------------------------------

def _peak_while_iterating(path: Path, prefetch: int = 0, keep: bool = False) -> int:
    kept = []
    gc.collect()
    tracemalloc.start()
    try:
        for frame in video.open_source(path).iter_frames(prefetch=prefetch):
            if keep:
                kept.append(frame)
            if frame.index < 10:
                time.sleep(0.005)  # a slow consumer lets the prefetch queue fill completely
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
        kept.clear()


@pytest.fixture(scope="module")
def short_and_long(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mem")
    frames = [make_frame(i, 128, 96) for i in range(50)]
    paths = {}
    for n in (150, 1500):
        paths[n] = folder / f"clip{n}.mp4"
        video.write_video(paths[n], (frames[i % 50] for i in range(n)), fps=30)
    return paths


def test_memory_flat_in_length(short_and_long):
    short, long = short_and_long[150], short_and_long[1500]
    # Sensitivity check: the same measurement sees accumulated frames (so the bound means
    # something): 150 kept frames of 128x96x3 are 5.5 MB.
    kept_short = _peak_while_iterating(short, keep=True)
    assert kept_short > 150 * 128 * 96 * 3
    for prefetch in (0, 4):
        p_short = _peak_while_iterating(short, prefetch)
        p_long = _peak_while_iterating(long, prefetch)
        assert p_short < kept_short / 5
        assert p_long <= 1.25 * p_short, (prefetch, p_short, p_long)
