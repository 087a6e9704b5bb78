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


@pytest.mark.parametrize("task", ["hold_and_wipe", "box_lift", "wipe_whiteboard"])
def test_fast_path_keeps_the_policy_pixels(task):
    """The fast path (coarse plane grid, frustum culling) renders the policy cameras as the reference path
    does: mean |diff| <= 1/255 per eye (measured: identical), at the start and mid-trial poses."""
    from chip_vla.tasks.env import TaskEnv
    from chip_vla.tasks.policy import make_expert
    from chip_vla.tasks.registry import load_task

    spec = load_task(task)
    env = TaskEnv(spec)
    obs = env.reset(1)
    policy = make_expert(spec)
    policy.reset(env, 1)
    ref, fast = StereoRenderer(env.g1, fast=False), StereoRenderer(env.g1)
    try:
        culled = 0
        for k in range(3):
            a, b = ref.stereo(env.sim.d), fast.stereo(env.sim.d)
            culled += fast._culler.culled
            for x, y in zip(a, b, strict=True):
                diff = np.abs(x.astype(int) - y.astype(int)).mean()
                assert diff <= 1.0, (task, k, diff)  # 1/255 of the range = 1 grey level
            for _ in range(40 if k < 2 else 0):  # 2 s of the expert trial between checks
                obs = env.step(policy.select_action(obs)).obs
        sa, sb = ref.scene(env.sim.d), fast.scene(env.sim.d)  # the scene view: a few floor pixels may round apart
        assert np.abs(sa.astype(int) - sb.astype(int)).mean() < 0.01
    finally:
        ref.close()
        fast.close()
    assert fast.fast and not ref.fast
    print(f"{task}: {culled} geoms culled over 3 pairs")


def test_frustum_culler_drops_geoms_behind_the_eyes(g1, data):
    """A geom put behind the head cameras is culled; the robot's own visible links are kept."""
    from chip_vla.runtime.sim.render_fast import FrustumCuller

    with StereoRenderer(g1) as r:
        r._update(data, "left")
        c = FrustumCuller(g1.model, [r._cam_ids["left"], r._cam_ids["right"]], r.stereo_size)
        n_before = r._scene.ngeom
        dropped = c.cull(r._scene, data)
        types = [r._scene.geoms[i].type for i in range(n_before)]
        assert types.count(mujoco.mjtGeom.mjGEOM_NONE) == dropped < n_before
        # the floor right under the robot is in view
        floor = next(i for i in range(n_before) if r._scene.geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM
                     and g1.model.geom_type[r._scene.geoms[i].objid] == mujoco.mjtGeom.mjGEOM_PLANE)
        assert types[floor] == mujoco.mjtGeom.mjGEOM_PLANE
        # both eyes 50 m up, looking at the sky: every model geom is behind them
        d2 = mujoco.MjData(g1.model)
        d2.qpos[:] = data.qpos
        mujoco.mj_forward(g1.model, d2)
        for cid in c.cam_ids:
            d2.cam_xpos[cid] = [0.0, 0.0, 50.0]
            d2.cam_xmat[cid] = np.diag([1.0, -1.0, -1.0]).ravel()  # camera -z = world +z
        r._update(d2, "left")
        c.cull(r._scene, d2)
        model_geoms = sum(r._scene.geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM for i in range(r._scene.ngeom))
        assert c.culled == model_geoms > n_before // 2
