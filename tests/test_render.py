"""Offscreen rendering: the binocular head pair, the scene view, the mp4 writer."""

from __future__ import annotations

import chip_vla  # noqa: F401, I001 - sets MUJOCO_GL=egl before mujoco is imported

# isort: split
import sys

import mujoco
import numpy as np
import pytest

from chip_vla.runtime.g1 import G1ModelConfig, StereoCameraConfig, build_model
from chip_vla.runtime.sim.render import Mp4Writer, RenderError, StereoRenderer, compose_frame


@pytest.fixture(scope="module")
def g1():
    return build_model()


@pytest.fixture(scope="module")
def data(g1):
    d = mujoco.MjData(g1.model)
    d.qpos[:] = g1.home_qpos
    mujoco.mj_forward(g1.model, d)
    return d


@pytest.fixture(scope="module")
def renderer(g1):
    r = StereoRenderer(g1)
    yield r
    r.close()


def test_stereo_pair_shapes_dtype_and_baseline(g1, data, renderer):
    cam = g1.config.cameras
    left, right = renderer.stereo(data)
    for img in (left, right):
        assert img.shape == (cam.height, cam.width, 3)
        assert img.dtype == np.uint8
        assert img.std() > 5.0, "an eye image is (nearly) uniform"
    # the two optical centres are baseline_m apart: the images must differ, but see the same scene
    diff = np.abs(left.astype(np.int16) - right.astype(np.int16))
    assert diff.mean() > 1.0
    assert (diff.max(axis=2) > 20).mean() > 0.01
    # the same call twice gives the same pair (no stale buffer, no eye swap)
    left2, right2 = renderer.stereo(data)
    np.testing.assert_array_equal(left, left2)
    np.testing.assert_array_equal(right, right2)


def test_stereo_matches_mujoco_renderer(g1, data, renderer, monkeypatch):
    """Our viewport rendering gives the same pixels as mujoco.Renderer of each named camera."""
    from mujoco.rendering.classic import gl_context

    from chip_vla.runtime.sim.render import _gl_context_class

    # the reference renderer on the same backend as ours (mujoco picked its own at import time)
    monkeypatch.setattr(gl_context, "GLContext", _gl_context_class())
    cam = g1.config.cameras
    left, right = renderer.stereo(data)
    with mujoco.Renderer(g1.model, cam.height, cam.width) as ref:
        for name, img in (("left", left), ("right", right)):
            ref.update_scene(data, name)
            np.testing.assert_array_equal(img, ref.render())


def test_resolution_follows_config():
    g1s = build_model(G1ModelConfig(cameras=StereoCameraConfig(width=96, height=64)))
    d = mujoco.MjData(g1s.model)
    d.qpos[:] = g1s.home_qpos
    mujoco.mj_forward(g1s.model, d)
    with StereoRenderer(g1s, scene_size=(120, 160)) as r:
        left, right = r.stereo(d)
        scene = r.scene(d)
    assert left.shape == right.shape == (64, 96, 3)
    assert scene.shape == (120, 160, 3)


def test_scene_not_blank_and_shows_the_robot(g1, data, renderer):
    img = renderer.scene(data)
    assert img.shape == (*renderer.scene_size, 3) and img.dtype == np.uint8
    assert img.std() > 10.0
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    # move the robot 30 m away: the view must change where the robot was
    d2 = mujoco.MjData(g1.model)
    d2.qpos[:] = g1.home_qpos
    d2.qpos[0] += 30.0
    mujoco.mj_forward(g1.model, d2)
    far = StereoRenderer.orbit_camera(data.xpos[g1.root_body], 2.0, 120.0, -15.0)
    a = renderer.scene(data, far)
    b = renderer.scene(d2, far)
    assert (np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2) > 30).mean() > 0.02


def test_force_arrow_is_drawn(g1, data, renderer):
    tip = data.site_xpos[g1.site("right_wrist")].copy()
    plain = renderer.scene(data)
    arrow = renderer.scene(data, arrows=[(tip - np.array([0.3, 0, 0]), np.array([0.3, 0, 0]), (1, 0, 0, 1))])
    changed = np.abs(plain.astype(np.int16) - arrow.astype(np.int16)).max(axis=2) > 30
    assert changed.sum() > 20
    # the changed pixels are red
    px = arrow[changed].astype(int)
    assert (px[:, 0] > px[:, 1] + 40).mean() > 0.5


def test_bad_camera_and_size_errors(g1, data, renderer):
    with pytest.raises(RenderError, match="unknown camera 'nose'"):
        renderer.scene(data, "nose")
    with pytest.raises(RenderError, match="offscreen buffer"):
        StereoRenderer(g1, scene_size=(4000, 4000))


@pytest.mark.parametrize("how", ["egl_missing", "disabled"])
def test_missing_gl_backend_gives_install_hint(g1, monkeypatch, how):
    if how == "egl_missing":  # as if libEGL could not be loaded: importing mujoco.egl fails
        monkeypatch.setenv("MUJOCO_GL", "egl")
        monkeypatch.setitem(sys.modules, "mujoco.egl", None)
    else:
        monkeypatch.setenv("MUJOCO_GL", "disabled")
    with pytest.raises(RenderError) as e:
        StereoRenderer(g1)
    msg = str(e.value)
    assert "libegl1" in msg and "MUJOCO_GL=osmesa" in msg and "libosmesa6" in msg


def test_mp4_writer_roundtrip(tmp_path, g1, data, renderer):
    import av

    left, right = renderer.stereo(data)
    scene = renderer.scene(data)
    frame = compose_frame(scene, left, right, "caption\nline 2")
    assert frame.shape[0] % 2 == 0 and frame.shape[1] % 2 == 0
    assert frame.shape[1] > scene.shape[1]  # eye column on the right
    path = tmp_path / "v.mp4"
    with Mp4Writer(path, fps=20) as w:
        for k in range(6):
            w.write(np.roll(frame, 4 * k, axis=1))
        with pytest.raises(ValueError, match="differs from the first frame"):
            w.write(frame[:100, :100])
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
        assert float(s.average_rate) == pytest.approx(20.0)
    assert len(frames) == 6
    assert frames[0].shape == frame.shape
    # lossy, but close to what was written
    assert np.abs(frames[0].astype(int) - frame.astype(int)).mean() < 12


def test_process_renderer_is_reused(g1, data):
    from chip_vla.runtime.sim.render import process_renderer

    a = process_renderer(g1, scene_size=(96, 128))
    assert process_renderer(g1, scene_size=(96, 128)) is a
    left, _ = a.stereo(data)
    assert left.shape == (g1.config.cameras.height, g1.config.cameras.width, 3)
    a.close()
    assert process_renderer(g1, scene_size=(96, 128)) is not a  # a closed one is replaced
    process_renderer(g1, scene_size=(96, 128)).close()
