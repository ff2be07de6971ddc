"""Rendering the co-simulation offscreen: the experiment's side-by-side video.

:func:`nsb.experiment.render` is the entry point; this module holds its parts:

- :class:`Scene`: the Panda (its visual meshes, from the same URDF as the plant) rendered by
  MuJoCo offscreen at a joint configuration, with the person's hand target (an orange sphere,
  with the spring to the TCP while in contact) and the TCP's path so far (a blue line) drawn
  into the scene as decoration geoms;
- :class:`Strip`: the plots below the scene (tank level ``E_t`` and β of both runs), drawn once
  by matplotlib and revealed up to the current time frame by frame;
- :func:`frames`: the composed frames of an experiment's runs side by side at given times;
- :func:`write_mp4`: H.264 MP4 through the ``ffmpeg`` binary of ``imageio-ffmpeg``.

Rendering reads the recordings only: it uses its own ``MjModel``/``MjData`` and never touches
the plant that produced them, so a run's figures are the same with and without a video.

Needs the ``sim`` extra and, for the MP4, the ``video`` extra (``imageio-ffmpeg``). Headless,
MuJoCo renders through EGL: set ``MUJOCO_GL=egl`` before ``mujoco`` is first imported (``nsb
experiment --video`` does so when no display is set). Library code prints nothing.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # importing nsb.video must not import mujoco (see headless_gl)
    from nsb.sim.loop import Recording

Array = npt.NDArray[np.float64]
Image = npt.NDArray[np.uint8]

FPS = 30
"""Frames per second of the video."""
SIZE = (960, 540)
"""Width and height of a frame, pixels."""
STRIP_HEIGHT = 140
"""Height of the plot strip below the scene, pixels."""
LABEL_HEIGHT = 26
"""Height of the label band at the top of each scene panel, pixels."""
PATH_EVERY = 0.02
"""Time between the drawn points of the TCP path, s."""

COLORS = {"constant": "#1f77b4", "bypass": "#d62728"}
"""Colour of each run in the strip and in its panel's label."""
TITLES = {"constant": "constant gain", "bypass": "bypass (adaptive β)"}

Progress = Callable[[int, int], None]
"""``progress(frames_done, frames_total)``."""


def headless_gl() -> None:
    """Selects EGL for MuJoCo's offscreen rendering when no display is available and
    ``MUJOCO_GL`` is unset. Effective only before ``mujoco`` is first imported."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def light(model: Any) -> None:
    """A brighter headlight than MuJoCo's default (the model has no lights); visual only."""
    model.vis.headlight.ambient[:] = 0.35
    model.vis.headlight.diffuse[:] = 0.6
    model.vis.headlight.specular[:] = 0.1


def add_geom(
    scn: Any,
    kind: Any,
    size: Sequence[float],
    pos: Sequence[float] | Array,
    rgba: Sequence[float],
    mat: Array | None = None,
) -> None:
    """Appends a decoration geom to the ``MjvScene`` ``scn`` (if it has room)."""
    import mujoco

    if scn.ngeom >= scn.maxgeom:
        return
    mujoco.mjv_initGeom(
        scn.geoms[scn.ngeom], kind, np.asarray(size, dtype=float), np.asarray(pos, dtype=float),
        (np.eye(3) if mat is None else mat).ravel(), np.asarray(rgba, dtype=np.float32),
    )  # fmt: skip
    scn.geoms[scn.ngeom].segid = -1  # decoration: background in segmentation rendering
    scn.ngeom += 1


def add_floor(scn: Any) -> None:
    """A 4 m × 4 m floor just below the base (the model has none)."""
    import mujoco

    add_geom(scn, mujoco.mjtGeom.mjGEOM_BOX, (2.0, 2.0, 0.005), (0.3, 0.0, -0.005), (0.78, 0.79, 0.8, 1))


class Scene:
    """Offscreen renderer of a MuJoCo arm with the hand target and TCP path as decorations.

    ``model`` defaults to the bundled Panda with its meshes (:func:`nsb.sim.compile_urdf`, the
    plant's model). The camera looks at ``lookat`` from ``distance`` m, ``azimuth`` and
    ``elevation`` degrees. :meth:`render` returns an ``(height, width, 3)`` uint8 image.
    """

    def __init__(
        self,
        width: int,
        height: int,
        model: Any = None,
        *,
        lookat: Sequence[float] = (0.3, 0.0, 0.5),
        distance: float = 1.3,
        azimuth: float = 125.0,
        elevation: float = -35.0,
        max_geom: int = 4000,
    ) -> None:
        import mujoco

        from nsb.sim.plant import compile_urdf

        self.model = compile_urdf() if model is None else model
        light(self.model)
        self.data = mujoco.MjData(self.model)
        try:
            self.renderer = mujoco.Renderer(self.model, height, width, max_geom=max_geom)
        except Exception as error:  # no GL context: say how to get one
            raise RuntimeError(
                f"cannot create a MuJoCo rendering context ({error}); headless, set "
                "MUJOCO_GL=egl before importing mujoco"
            ) from error
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.lookat[:] = lookat
        self.camera.distance = distance
        self.camera.azimuth = azimuth
        self.camera.elevation = elevation
        self.option = mujoco.MjvOption()
        # The backdrop: a wall 4 m behind the look-at point, facing the camera.
        az, el = np.radians(azimuth), np.radians(elevation)
        forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        horizontal = np.array([forward[0], forward[1], 0.0]) / np.hypot(forward[0], forward[1])
        self._backdrop = np.asarray(lookat, dtype=float) + 4.0 * horizontal
        side = np.cross([0.0, 0.0, 1.0], horizontal)
        self._backdrop_mat = np.column_stack([horizontal, side, [0.0, 0.0, 1.0]])
        self._mujoco = mujoco

    def close(self) -> None:
        """Frees the rendering context."""
        self.renderer.close()

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _update(self, q: Array, path: Array | None, hand: Array | None, tcp: Array | None) -> None:
        mj = self._mujoco
        self.data.qpos[: len(q)] = q
        mj.mj_kinematics(self.model, self.data)
        self.renderer.update_scene(self.data, self.camera, self.option)
        scn = self.renderer.scene
        # Floor and a backdrop behind the arm, as seen from the camera (decorations).
        add_floor(scn)
        add_geom(scn, mj.mjtGeom.mjGEOM_BOX, (0.05, 8.0, 8.0), self._backdrop, (0.88, 0.9, 0.93, 1), self._backdrop_mat)
        if path is not None and len(path) > 1:
            # Lines, not capsules: a few hundred capsules cost a software renderer ~0.5 s a frame.
            rgba = np.array([0.12, 0.47, 0.71, 1.0], dtype=np.float32)
            for a, b in zip(path[:-1], path[1:]):
                if scn.ngeom >= scn.maxgeom:
                    break
                g = scn.geoms[scn.ngeom]
                mj.mjv_initGeom(g, mj.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
                mj.mjv_connector(g, mj.mjtGeom.mjGEOM_LINE, 3.0, a, b)
                g.segid = -1
                scn.ngeom += 1
        if hand is not None and np.all(np.isfinite(hand)):
            add_geom(scn, mj.mjtGeom.mjGEOM_SPHERE, (0.018, 0, 0), hand, (1.0, 0.55, 0.0, 1.0))
            if tcp is not None and scn.ngeom < scn.maxgeom:
                g = scn.geoms[scn.ngeom]
                mj.mjv_initGeom(g, mj.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                                np.array([1.0, 0.55, 0.0, 0.8], dtype=np.float32))  # fmt: skip
                mj.mjv_connector(g, mj.mjtGeom.mjGEOM_CAPSULE, 0.004, tcp, hand)
                g.segid = -1
                scn.ngeom += 1

    def render(
        self,
        q: Array,
        *,
        path: Array | None = None,
        hand: Array | None = None,
        tcp: Array | None = None,
    ) -> Image:
        """The arm at ``q`` with the TCP ``path`` so far (points, (k, 3)), the ``hand`` target
        and, with ``tcp``, the spring from the TCP to the hand."""
        self._update(q, path, hand, tcp)
        image: Image = self.renderer.render()
        return image

    def robot_mask(self, q: Array) -> npt.NDArray[np.bool_]:
        """Pixels that show the arm's own geoms at ``q`` (segmentation rendering; no
        decorations): to check what a frame shows."""
        self.renderer.enable_segmentation_rendering()
        try:
            self._update(q, None, None, None)
            seg = self.renderer.render()
        finally:
            self.renderer.disable_segmentation_rendering()
        # The floor is the last (decoration) geom: keep only the model's geoms.
        mask: npt.NDArray[np.bool_] = (
            (seg[..., 1] == int(self._mujoco.mjtObj.mjOBJ_GEOM)) & (seg[..., 0] >= 0) & (seg[..., 0] < self.model.ngeom)
        )
        return mask


class Strip:
    """The tank level and β of every run against time, revealed up to the current time.

    Drawn once by matplotlib (``width`` × ``height`` pixels) with the whole curves and once
    without; :meth:`at` composes the two at time ``t`` (curves up to ``t``, a cursor at ``t``).
    """

    def __init__(
        self,
        recordings: Mapping[str, Recording],
        width: int,
        height: int,
        contact: tuple[float, float] | None = None,
    ) -> None:
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.figure import Figure

        dpi = 100
        fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        axes = fig.subplots(1, 2)
        fig.subplots_adjust(left=0.07, right=0.99, bottom=0.2, top=0.86, wspace=0.16)
        lines = []
        t_end = max(float(r.t[-1]) for r in recordings.values())
        for ax, field, title in zip(axes, ("tank_energy", "beta"), ("tank level $E_t$ [J]", "β")):
            for variant, rec in recordings.items():
                (line,) = ax.plot(rec.t, rec[field], color=COLORS.get(variant, "k"), lw=1.4, label=variant)
                lines.append(line)
            if contact is not None:
                ax.axvspan(*contact, color="0.92", zorder=0)
            ax.set_xlim(0.0, t_end)
            ax.set_title(title, fontsize=9, pad=2)
            ax.tick_params(labelsize=7, pad=1)
            ax.set_xlabel("t [s]", fontsize=7, labelpad=0)
            ax.margins(y=0.15)
        axes[1].legend(fontsize=7, loc="upper right", frameon=False, ncol=2)
        self.full = _draw(fig)
        for line in lines:
            line.set_visible(False)
        self.empty = _draw(fig)
        # Pixel column of t in each axes (image rows from the top).
        self._axes = []
        for ax in axes:
            x0, y0, x1, y1 = ax.get_window_extent().extents
            self._axes.append((ax.get_xlim(), (x0, x1), (height - y1, height - y0)))
        self.height, self.width = height, width

    def at(self, t: float) -> Image:
        """The strip with the curves drawn up to time ``t``."""
        image = self.empty.copy()
        for (t0, t1), (x0, x1), (r0, r1) in self._axes:
            col = int(round(x0 + (x1 - x0) * (t - t0) / (t1 - t0))) if t1 > t0 else int(x1)
            col = min(max(col, int(x0)), int(x1))
            rows = slice(int(r0), int(r1))
            image[rows, int(x0) : col + 1] = self.full[rows, int(x0) : col + 1]
            image[rows, col] = (120, 120, 120)
        return image


def _draw(fig: Any) -> Image:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas: Any = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    image: Image = np.ascontiguousarray(rgba[..., :3])
    return image


@functools.lru_cache(maxsize=1)
def _font() -> Any:
    from matplotlib import font_manager
    from PIL import ImageFont

    # matplotlib's DejaVu Sans (it has β), at a pixel size that fits the band.
    return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 15)


def _label(image: Image, text: str, color: str, extra: str = "") -> None:
    """Writes ``text`` (and ``extra``, right-aligned) into the label band of a panel."""
    from PIL import Image as PILImage
    from PIL import ImageColor, ImageDraw

    band = PILImage.new("RGB", (image.shape[1], LABEL_HEIGHT), (255, 255, 255))
    draw = ImageDraw.Draw(band)
    font = _font()
    draw.text((8, 4), text, fill=ImageColor.getrgb(color), font=font)
    if extra:
        width = draw.textlength(extra, font=font)
        draw.text((image.shape[1] - 8 - width, 4), extra, fill=(60, 60, 60), font=font)
    image[:LABEL_HEIGHT] = np.asarray(band)


def _index(rec: Recording, t: float) -> int:
    return int(min(max(round(t / rec.dt), 0), len(rec) - 1))


def frames(
    recordings: Mapping[str, Recording],
    times: Sequence[float] | Array,
    *,
    size: tuple[int, int] = SIZE,
    contact: tuple[float, float] | None = None,
    scene: Scene | None = None,
) -> Iterator[Image]:
    """The frames at ``times``: the runs side by side (in ``recordings`` order), each panel with
    its label and time, the hand target and TCP path, and the :class:`Strip` below."""
    width, height = size
    n = len(recordings)
    panel_w = width // n
    panel_h = height - STRIP_HEIGHT
    own = scene is None
    scene = scene or Scene(panel_w, panel_h - LABEL_HEIGHT)
    strip = Strip(recordings, width, STRIP_HEIGHT, contact)
    every = {v: max(1, int(round(PATH_EVERY / r.dt))) for v, r in recordings.items()}
    try:
        for t in times:
            frame = np.full((height, width, 3), 255, dtype=np.uint8)
            for i, (variant, rec) in enumerate(recordings.items()):
                k = _index(rec, float(t))
                path = np.vstack([rec.tcp[: k + 1 : every[variant]], rec.tcp[k]])
                hand = rec.hand[k] if rec.contact[k] else None
                panel = frame[:panel_h, i * panel_w : (i + 1) * panel_w]
                panel[LABEL_HEIGHT:] = scene.render(rec.q[k], path=path, hand=hand, tcp=rec.tcp[k])
                extra = f"t = {rec.t[k]:5.2f} s   E_t {rec['tank_energy'][k]:6.3f} J   β {rec['beta'][k]:5.3f}"
                _label(panel, TITLES.get(variant, variant), COLORS.get(variant, "#000000"), extra)
            frame[panel_h:] = strip.at(float(t))
            yield frame
    finally:
        if own:
            scene.close()


def write_mp4(
    path: str | Path,
    images: Iterator[Image],
    *,
    size: tuple[int, int] = SIZE,
    fps: int = FPS,
    total: int | None = None,
    progress: Progress | None = None,
) -> Path:
    """Encodes ``images`` (``(height, width, 3)`` uint8, ``size`` = (width, height)) as an
    H.264 MP4 (yuv420p, plays everywhere) with the ffmpeg binary of ``imageio-ffmpeg``."""
    require_ffmpeg()
    import imageio_ffmpeg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio_ffmpeg.write_frames(
        str(path), size, fps=fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
        quality=7, macro_block_size=2, ffmpeg_log_level="error",
    )  # fmt: skip
    done = 0
    try:
        for image in images:
            if done == 0:
                writer.send(None)  # starts ffmpeg once the first frame exists
            writer.send(np.ascontiguousarray(image).tobytes())
            done += 1
            if progress is not None:
                progress(done, total if total is not None else done)
    except BaseException:
        writer.close()
        path.unlink(missing_ok=True)  # no half-written video
        raise
    writer.close()
    return path


def frame_times(duration: float, fps: int = FPS) -> Array:
    """``0, 1/fps, …`` up to ``duration`` (inclusive when it falls on a frame)."""
    n = int(np.floor(duration * fps + 1e-9)) + 1
    times: Array = np.arange(n, dtype=np.float64) / fps
    return times


def require_ffmpeg() -> None:
    """Raises an ``ImportError`` that names the extra when ``imageio-ffmpeg`` is missing."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise ImportError("writing a video needs imageio-ffmpeg: pip install 'nullspace-bypass[sim,video]'") from None
