"""Offscreen rendering of the G1: the binocular head pair, a scene view, and a small mp4 writer.

:class:`StereoRenderer` owns **one** OpenGL context (EGL by default, ``MUJOCO_GL``), one
``MjrContext`` and one ``MjvScene``; make one per process (a GL context must not cross a
``fork``) and reuse it. Each call renders into the model's offscreen buffer through a viewport of
the requested size, so the stereo pair (``left``/``right`` at the
:class:`~chip_vla.runtime.g1.StereoCameraConfig` resolution) and the larger ``scene`` view share
the context. The pair is built from one ``mjv_updateScene`` (the geometry is the same for both
eyes; only the camera moves). ``fast=True`` (default) adds the pixel-preserving speed-ups of
:mod:`chip_vla.runtime.sim.render_fast` (coarse plane tessellation, frustum culling); ``fast=False``
is the reference path.

Images are uint8 RGB, (H, W, 3), row 0 at the top.

:class:`Mp4Writer` encodes frames with PyAV (H.264, yuv420p); :func:`compose_frame` lays out one
video frame: the scene view on the left, the left/right eye images stacked on the right, and an
optional caption.
"""

from __future__ import annotations

import atexit
import os
import weakref
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.g1 import G1Model
from chip_vla.runtime.sim.render_fast import FrustumCuller, make_context

STEREO_CAMERAS = ("left", "right")
SCENE_CAMERA = "scene"
_INSTALL_HINT = ("install libegl1 (apt-get install libegl1) for MUJOCO_GL=egl, or set MUJOCO_GL=osmesa "
                 "with libosmesa6 installed (apt-get install libosmesa6)")


class RenderError(ChipRuntimeError, RuntimeError):
    """Offscreen rendering is unavailable or was misused (unknown camera, image too large)."""


def _gl_context_class():
    """The GLContext class for ``MUJOCO_GL`` (egl by default, as ``import chip_vla`` sets it).

    Chosen here rather than taken from ``mujoco.GLContext``: mujoco picks its backend once, at its own
    import, which may have run before ``chip_vla`` set ``MUJOCO_GL`` (then it falls back to GLFW,
    which needs a display). A backend that cannot load gives one clear error with the fix.
    """
    import importlib

    backend = os.environ.get("MUJOCO_GL", "").lower().strip() or "egl"
    if backend in ("disable", "disabled", "off", "false", "0"):
        raise RenderError(f"offscreen OpenGL is disabled (MUJOCO_GL={backend}). Fix: {_INSTALL_HINT}.")
    modname = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa"}.get(backend)
    try:
        if modname is None:  # glfw / glx: whatever mujoco picked (needs a display)
            from mujoco.rendering.classic import gl_context

            cls = getattr(gl_context, "GLContext", None)
        else:
            cls = importlib.import_module(modname).GLContext
    except Exception as e:  # noqa: BLE001 - any loader failure means "no offscreen GL"
        raise RenderError(f"offscreen OpenGL is unavailable (MUJOCO_GL={backend}): {type(e).__name__}: {e}. "
                          f"Fix: {_INSTALL_HINT}.") from e
    if cls is None:
        raise RenderError(f"offscreen OpenGL is unavailable (MUJOCO_GL={backend}). Fix: {_INSTALL_HINT}.")
    return cls


def _close_quietly(ref: weakref.ref) -> None:
    r = ref()
    if r is not None:
        r.close()


class StereoRenderer:
    """Renders the head's ``left``/``right`` cameras and the ``scene`` camera of a G1 model.

    stereo_size: (H, W) of each eye; default the model's ``G1ModelConfig.cameras`` resolution.
    scene_size: (H, W) of the scene view; at most the model's offscreen buffer (``offheight`` x
    ``offwidth``, 480 x 640 for the G1 scene).
    fast: the pixel-preserving fast path (:mod:`~chip_vla.runtime.sim.render_fast`); False: the reference.
    """

    def __init__(self, g1: G1Model | mujoco.MjModel, stereo_size: tuple[int, int] | None = None,
                 scene_size: tuple[int, int] = (480, 640), max_geom: int = 10000, fast: bool = True):
        self._gl = None
        self._ctx = None
        if isinstance(g1, G1Model):
            model = g1.model
            cam = g1.config.cameras
            default_stereo = (cam.height, cam.width)
        else:
            model = g1
            default_stereo = (128, 128)
        self.model = model
        self.stereo_size = tuple(int(v) for v in (stereo_size or default_stereo))
        self.scene_size = tuple(int(v) for v in scene_size)
        self._buf_hw = (int(model.vis.global_.offheight), int(model.vis.global_.offwidth))
        for what, (h, w) in (("stereo_size", self.stereo_size), ("scene_size", self.scene_size)):
            if h < 1 or w < 1 or h > self._buf_hw[0] or w > self._buf_hw[1]:
                raise RenderError(f"{what} {h}x{w} (HxW) does not fit the model's offscreen buffer "
                                  f"{self._buf_hw[0]}x{self._buf_hw[1]}; accepted: 1..{self._buf_hw[0]} x "
                                  f"1..{self._buf_hw[1]} (raise visual/global offheight/offwidth in the model)")
        self._cam_ids = {}
        for name in (*STEREO_CAMERAS, SCENE_CAMERA):
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if i >= 0:
                self._cam_ids[name] = i
        missing = [n for n in STEREO_CAMERAS if n not in self._cam_ids]
        if missing:
            names = [model.camera(k).name for k in range(model.ncam)]
            raise RenderError(f"model has no camera(s) {missing}; cameras are: {names} (build it with "
                              f"chip_vla.runtime.g1.build_model)")
        cls = _gl_context_class()
        try:
            self._gl = cls(self._buf_hw[1], self._buf_hw[0])
            self._gl.make_current()
            font = mujoco.mjtFontScale.mjFONTSCALE_150.value
            self._ctx = make_context(model, font) if fast else mujoco.MjrContext(model, font)
        except Exception as e:  # noqa: BLE001 - EGL/OSMesa raise ImportError, RuntimeError or GLError
            self.close()
            backend = os.environ.get("MUJOCO_GL", "") or "egl"
            raise RenderError(f"cannot create an offscreen OpenGL context (MUJOCO_GL={backend}): "
                              f"{type(e).__name__}: {e}. Fix: {_INSTALL_HINT}.") from e
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self._opt = mujoco.MjvOption()
        self._cams = {}
        for name, i in self._cam_ids.items():
            c = mujoco.MjvCamera()
            c.type = mujoco.mjtCamera.mjCAMERA_FIXED
            c.fixedcamid = i
            self._cams[name] = c
        self.fast = fast
        self._culler = FrustumCuller(model, [self._cam_ids[n] for n in STEREO_CAMERAS], self.stereo_size) \
            if fast else None
        self.frames_rendered = 0
        atexit.register(_close_quietly, weakref.ref(self))  # before EGL's own atexit terminate runs

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        if self._ctx is not None:
            try:
                if self._gl is not None:
                    self._gl.make_current()
                self._ctx.free()
            except Exception:  # noqa: BLE001 - freeing at interpreter exit may fail harmlessly
                pass
            self._ctx = None
        if self._gl is not None:
            try:
                self._gl.free()
            except Exception:  # noqa: BLE001
                pass
            self._gl = None

    def __enter__(self) -> StereoRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    # ------------------------------------------------------------------ rendering
    def _check_open(self) -> None:
        if self._ctx is None:
            raise RenderError("StereoRenderer was closed; make a new one")
        self._gl.make_current()

    def _update(self, data: mujoco.MjData, camera: str | mujoco.MjvCamera) -> None:
        if isinstance(camera, mujoco.MjvCamera):
            cam = camera
        elif camera in self._cams:
            cam = self._cams[camera]
        else:
            raise RenderError(f"unknown camera {camera!r}; cameras are: {', '.join(self._cams)} "
                              f"(or pass a mujoco.MjvCamera)")
        mujoco.mjv_updateScene(self.model, data, self._opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value,
                               self._scene)

    def _draw(self, hw: tuple[int, int]) -> np.ndarray:
        h, w = hw
        rect = mujoco.MjrRect(0, 0, w, h)
        mujoco.mjr_render(rect, self._scene, self._ctx)
        out = np.empty((h, w, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(out, None, rect, self._ctx)
        self.frames_rendered += 1
        return np.ascontiguousarray(out[::-1])  # OpenGL rows start at the bottom

    def stereo(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """The binocular pair (left, right), each uint8 (H, W, 3) at :attr:`stereo_size`."""
        self._check_open()
        self._update(data, STEREO_CAMERAS[0])
        if self._culler is not None:
            self._culler.cull(self._scene, data)
        left = self._draw(self.stereo_size)
        # same geometry, other eye: only the camera changes
        mujoco.mjv_updateCamera(self.model, data, self._cams[STEREO_CAMERAS[1]], self._scene)
        right = self._draw(self.stereo_size)
        return left, right

    def scene(self, data: mujoco.MjData, camera: str | mujoco.MjvCamera = SCENE_CAMERA,
              arrows: Sequence[tuple[np.ndarray, np.ndarray, Sequence[float]]] = ()) -> np.ndarray:
        """The scene view, uint8 (H, W, 3) at :attr:`scene_size`, from a model camera or a ``MjvCamera``.

        arrows: (start (3,), vector (3,), rgba) in world coordinates [m], drawn on top of the scene
        (e.g. an external force at a wrist, scaled to metres).
        """
        self._check_open()
        self._update(data, camera)
        for start, vec, rgba in arrows:
            self._add_arrow(np.asarray(start, float), np.asarray(vec, float), rgba)
        return self._draw(self.scene_size)

    def _add_arrow(self, start: np.ndarray, vec: np.ndarray, rgba: Sequence[float], width: float = 0.012) -> None:
        scn = self._scene
        if scn.ngeom >= scn.maxgeom or not np.linalg.norm(vec) > 1e-9:
            return
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9),
                            np.asarray(rgba, np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, width, start, start + vec)
        scn.ngeom += 1

    @staticmethod
    def orbit_camera(lookat: Sequence[float], distance: float = 1.8, azimuth_deg: float = 120.0,
                     elevation_deg: float = -15.0) -> mujoco.MjvCamera:
        """A free camera orbiting ``lookat`` (world) — e.g. a closer view of one hand."""
        c = mujoco.MjvCamera()
        c.type = mujoco.mjtCamera.mjCAMERA_FREE
        c.lookat[:] = lookat
        c.distance = distance
        c.azimuth = azimuth_deg
        c.elevation = elevation_deg
        return c


_PER_PROCESS: dict[tuple, StereoRenderer] = {}


def process_renderer(g1: G1Model, stereo_size: tuple[int, int] | None = None,
                     scene_size: tuple[int, int] = (480, 640)) -> StereoRenderer:
    """The one :class:`StereoRenderer` of this process for ``g1`` (made on first use, reused after)."""
    key = (os.getpid(), id(g1.model), stereo_size, tuple(scene_size))
    r = _PER_PROCESS.get(key)
    if r is None or r._ctx is None:
        r = _PER_PROCESS[key] = StereoRenderer(g1, stereo_size, scene_size)
    return r


# ----------------------------------------------------------------------------- video
def resize_nearest(img: np.ndarray, h: int, w: int) -> np.ndarray:
    if img.shape[:2] == (h, w):
        return img
    import cv2

    interp = cv2.INTER_AREA if h < img.shape[0] else cv2.INTER_NEAREST
    return cv2.resize(img, (w, h), interpolation=interp)


def compose_frame(scene: np.ndarray, left: np.ndarray | None = None, right: np.ndarray | None = None,
                  caption: str | None = None) -> np.ndarray:
    """One video frame: ``scene`` with the two eye images stacked at its right, ``caption`` on top.

    The eye column is half the scene's height per eye (square-ish); the result has even sides.
    """
    H, W = scene.shape[:2]
    parts = [scene]
    if left is not None and right is not None:
        eh = H // 2
        ew = int(round(eh * left.shape[1] / left.shape[0]))
        col = np.concatenate([resize_nearest(left, eh, ew), resize_nearest(right, H - eh, ew)], axis=0)
        parts.append(col)
    frame = np.ascontiguousarray(np.concatenate(parts, axis=1))
    if caption:
        import cv2

        for k, line in enumerate(caption.splitlines()):
            y = 22 + 22 * k
            cv2.putText(frame, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(frame, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        if left is not None and right is not None:
            for txt, yy in (("left eye", 16), ("right eye", H // 2 + 16)):
                cv2.putText(frame, txt, (W + 6, yy), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1, cv2.LINE_AA)
    h2, w2 = frame.shape[0] // 2 * 2, frame.shape[1] // 2 * 2  # yuv420p needs even sides
    return frame[:h2, :w2]


class Mp4Writer:
    """H.264 mp4 (yuv420p) through PyAV; every frame must have the size of the first."""

    def __init__(self, path: str | Path, fps: float = 20.0, crf: int = 23):
        import av

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = fps
        self._container = av.open(str(self.path), mode="w")
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        from fractions import Fraction

        self._stream = self._container.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        self._stream.pix_fmt = "yuv420p"
        if codec == "libx264":
            self._stream.options = {"crf": str(crf), "preset": "veryfast"}
        self._size: tuple[int, int] | None = None
        self.n_frames = 0

    def write(self, frame: np.ndarray) -> None:
        import av

        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"Mp4Writer.write expects uint8 (H, W, 3), got {frame.dtype} {frame.shape}")
        h, w = frame.shape[0] // 2 * 2, frame.shape[1] // 2 * 2
        if self._size is None:
            self._size = (h, w)
            self._stream.height, self._stream.width = h, w
        elif (h, w) != self._size:
            raise ValueError(f"Mp4Writer.write: frame {h}x{w} differs from the first frame {self._size[0]}x"
                             f"{self._size[1]}")
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame[:h, :w]), format="rgb24")
        for pkt in self._stream.encode(vf):
            self._container.mux(pkt)
        self.n_frames += 1

    def close(self) -> None:
        if self._container is None:
            return
        if self.n_frames:
            for pkt in self._stream.encode():
                self._container.mux(pkt)
        self._container.close()
        self._container = None

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

