"""The experiment's video (nsb.video, nsb.experiment.render, ``nsb experiment --video``).

- Ten frames rendered offscreen with EGL (``MUJOCO_GL=egl``, set in conftest.py) are not blank:
  the arm covers a good part of each panel (segmentation rendering: the pixels of the model's
  own geoms), its pixels change between frames while the hand pulls it, and each panel shows
  its own run. In the real experiment the two runs coincide to ~2e-5 rad (the simulated person
  is stiff), so no difference could be seen; the test therefore replaces the bypass run's
  joint path by a copy that drifts away from the constant run's after 2 s (joint 1 turns by up
  to 0.4 rad), and checks that the halves are identical before and differ after.
- ``nsb experiment --video`` leaves ``summary.json`` bit-identical (rendering reads the
  recordings only) and writes a 960×540, 30 fps H.264 MP4 with one frame per 1/30 s; in a
  non-terminal the CLI writes no progress bar (no carriage return).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np
import pytest

from nsb import cli, experiment, video
from nsb.sim import Recording

DURATION = 4.0  # the hand holds from 2 s on and pulls 0.1 m along +x until 4 s


@pytest.fixture(scope="module")
def short_run() -> experiment.Result:
    return experiment.run(experiment.Config(duration=DURATION), log=False)


def _diverged(result: experiment.Result) -> dict[str, Recording]:
    """The constant run, and the bypass run with joint 1 drifting away after 2 s."""
    bypass = copy.copy(result.recordings["bypass"])
    bypass.q = bypass.q.copy()
    bypass.q[:, 0] += 0.2 * np.clip(bypass.t - 2.0, 0.0, None)
    return {"constant": result.recordings["constant"], "bypass": bypass}


def test_egl_is_the_backend() -> None:
    assert os.environ.get("MUJOCO_GL") == "egl"


def test_ten_frames_are_not_blank(short_run: experiment.Result) -> None:
    recordings = _diverged(short_run)
    times = np.concatenate([[0.0, 2.0], np.linspace(2.3, 3.7, 8)])
    width, height = video.SIZE
    panel_w, panel_h = width // 2, height - video.STRIP_HEIGHT
    scene = video.Scene(panel_w, panel_h - video.LABEL_HEIGHT)
    try:
        frames = list(video.frames(recordings, times, scene=scene))
        masks = [scene.robot_mask(recordings["constant"].q[video._index(recordings["constant"], t)]) for t in times]
        scene.option.geomgroup[1] = 0  # hide the arm's (visual, group 1) geoms
        empty = scene.render(recordings["constant"].q[0]).astype(int)
    finally:
        scene.close()
    assert len(frames) == 10
    scene_rows = slice(video.LABEL_HEIGHT, panel_h)  # below the label band
    for i, (frame, mask) in enumerate(zip(frames, masks)):
        assert frame.shape == (height, width, 3) and frame.dtype == np.uint8
        left = frame[scene_rows, :panel_w].astype(int)
        assert left.std() > 20, (i, left.std())  # not a flat image
        # The arm fills 2–40 % of its panel, and is drawn there: those pixels differ from the
        # scene rendered without the arm.
        area = mask.mean()
        assert 0.02 < area < 0.4, (i, area)
        assert np.abs(left[mask] - empty[mask]).max(axis=1).mean() > 30, i
    # The arm's pixels change between frames: before 2 s its null-space motion (the TCP holds
    # still), then the pull (the TCP moves 1 mm from 2.0 to 2.3 s, the fewest changed pixels:
    # ~100; up to ~1800 at full speed).
    for i in range(len(frames) - 1):
        changed = masks[i] ^ masks[i + 1]
        assert changed.sum() > 50, (i, int(changed.sum()))
        a = frames[i][scene_rows, :panel_w].astype(int)
        b = frames[i + 1][scene_rows, :panel_w].astype(int)
        # ... and so do the composed frames there (the same renderer, so the same pixels).
        moved = (np.abs(a - b).max(axis=2) > 30) & (masks[i] | masks[i + 1])
        assert moved.sum() > 30, (i, int(moved.sum()))

    # Left and right show their own runs: the same scene while the runs agree (at 0 s exactly;
    # at 2 s up to ~1e-6 rad, a few pixels off by a few levels), different once the bypass run
    # has diverged.
    def halves_differ(frame: np.ndarray) -> float:
        diff = np.abs(frame[scene_rows, :panel_w].astype(int) - frame[scene_rows, panel_w : 2 * panel_w])
        return float((diff.max(axis=2) > 30).mean())

    np.testing.assert_array_equal(frames[0][scene_rows, :panel_w], frames[0][scene_rows, panel_w:])
    assert halves_differ(frames[1]) == 0.0
    assert halves_differ(frames[-1]) > 0.01, halves_differ(frames[-1])
    # The strip below shows the curves up to the current time: it grows between frames.
    assert not np.array_equal(frames[2][panel_h:], frames[-1][panel_h:])


def test_video_leaves_summary_bit_identical(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    import imageio_ffmpeg

    common = ["experiment", "--duration", "3", "--no-plots"]
    assert cli.main([*common, "--out", str(tmp_path / "plain")]) == 0
    assert cli.main([*common, "--out", str(tmp_path / "video"), "--video"]) == 0
    out, err = capfd.readouterr()
    plain = (tmp_path / "plain" / "summary.json").read_bytes()
    with_video = (tmp_path / "video" / "summary.json").read_bytes()
    assert plain == with_video
    for variant in ("constant", "bypass"):
        a = experiment.read_npz(tmp_path / "plain" / f"{variant}.npz")
        b = experiment.read_npz(tmp_path / "video" / f"{variant}.npz")
        np.testing.assert_array_equal(a.report, b.report)
        np.testing.assert_array_equal(a.q, b.q)
    mp4 = tmp_path / "video" / "experiment.mp4"
    assert f"video: {mp4}" in out
    assert "\r" not in out + err  # no progress bar outside a terminal
    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    assert meta["size"] == video.SIZE and meta["fps"] == 30.0 and meta["codec"] == "h264", meta
    n = sum(1 for _ in reader)
    assert n == len(video.frame_times(3.0)) == 91, n


def test_render_without_ffmpeg_names_the_extra(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    status = cli.main(["experiment", "--duration", "3", "--out", str(tmp_path), "--video"])
    assert status == 1
    assert "nullspace-bypass[sim,video]" in capfd.readouterr().err
    assert not (tmp_path / "summary.json").exists()  # failed before running anything
