"""The mjlab task's CHIP perturbation term (torch) against a stub entity: ranges, trapezoid, compliance modes,
the wrench written at the wrist 3-point points. The full mjlab env is smoke-tested by
``python -m chip_vla.chip.mjlab_task`` (warp kernels compile for minutes on CPU: not a unit test)."""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np
import torch

from chip_vla.chip.mjlab_task import WRIST_OFFSETS, chip_perturbation, quat_apply


class StubEntity:
    def __init__(self, E: int) -> None:
        self.E = E
        self.data = SimpleNamespace(body_link_quat_w=torch.tensor([1.0, 0, 0, 0]).repeat(E, 8, 1),
                                    body_link_pos_w=torch.zeros(E, 8, 3), body_com_pos_w=torch.zeros(E, 8, 3))
        self.force = self.torque = None

    def find_bodies(self, names, preserve_order=True):
        return [3, 7], list(names)

    def write_external_wrench_to_sim(self, force, torque, body_ids=None, env_ids=None):
        self.force, self.torque = force.clone(), torque.clone()


def make(E: int = 256, **params):
    ent = StubEntity(E)
    env = SimpleNamespace(scene={"robot": ent}, num_envs=E, device="cpu", step_dt=0.02)
    cfg = SimpleNamespace(params={"asset_cfg": SimpleNamespace(name="robot"), **params})
    return chip_perturbation(cfg, env), env, ent


def test_mjlab_perturbation_ranges_and_wrench():
    torch.manual_seed(0)
    term, env, ent = make()
    mags, peaks, durs = [], [], []
    for _ in range(600):
        term(env, None, asset_cfg=None)
        mags.append(ent.force.norm(dim=-1))
        peaks.append(term.peak[term.active])
        durs.append(term.duration[term.active])
        lever = torch.tensor(WRIST_OFFSETS)  # identity body rotation: the offset itself
        torch.testing.assert_close(ent.torque, torch.cross(lever.expand_as(ent.force), ent.force, dim=-1))
    mags, peaks, durs = torch.stack(mags), torch.cat(peaks), torch.cat(durs)
    assert float(mags.max()) <= 40.0 + 1e-5 and float(peaks.max()) <= 40.0 and float(peaks.max()) > 35.0
    assert float(durs.min()) >= 1.0 and float(durs.max()) <= 3.0
    assert 0.2 < float((mags > 0).float().mean()) < 0.9
    c = term.compliance
    assert float(c.min()) >= 0 and float(c.max()) <= 0.05 + 1e-6
    assert float((c == 0).float().mean()) > 0.1 and float((c >= 0.05 - 1e-6).float().mean()) > 0.1


def test_quat_apply_rotates():
    q = torch.tensor([[0.7071067811865476, 0.0, 0.0, 0.7071067811865476]])  # +90 deg about z
    torch.testing.assert_close(quat_apply(q, torch.tensor([[1.0, 0.0, 0.0]])), torch.tensor([[0.0, 1.0, 0.0]]))


def test_mjlab_perturbation_falcon_has_no_compliance():
    term, env, _ = make(use_compliance=False)
    for _ in range(200):
        term(env, None, asset_cfg=None)
    assert not term.compliance.any()


def test_mjlab_displacement_cap():
    """With ``max_displacement_m`` the goal shift (1/k)|f| stays under the cap; peaks under max_force_n."""
    torch.manual_seed(1)
    term, env, ent = make(max_force_n=20.0, max_displacement_m=0.15)
    worst = 0.0
    for _ in range(600):
        term(env, None, asset_cfg=None)
        worst = max(worst, float((term.compliance * ent.force.norm(dim=-1)).max()))
        assert float(term.peak.max()) <= 20.0 + 1e-5
    assert 0.1 < worst <= 0.15 + 1e-6


ARM_XML = """<mujoco><option gravity="0 0 0"/><worldbody>
  <body name="upper" pos="0 0 1"><joint type="ball"/><geom type="capsule" size="0.03" fromto="0 0 0 0.3 0 0" mass="1"/>
    <body name="wrist" pos="0.3 0 0" quat="0.9 0.1 0.3 0.2"><joint type="hinge" axis="0 1 0"/>
      <joint type="hinge" axis="0 0 1"/>
      <inertial pos="0.05 0.02 -0.03" mass="0.5" diaginertia="1e-3 1e-3 1e-3"/>
      <site name="point" pos="0.18 -0.025 0"/></body></body></worldbody></mujoco>"""


def test_mjlab_wrench_is_a_pure_force_at_the_site():
    """The term's (force, torque) written to ``xfrc_applied`` (applied at the body COM) gives the same
    generalized force as the bare force at the 3-point site (``mj_applyFT`` at the point), checked in MuJoCo
    on a body whose COM is away from its frame origin; the old lever (from the frame origin) does not."""
    m = mujoco.MjModel.from_xml_string(ARM_XML)
    d = mujoco.MjData(m)
    d.qpos[:] = np.random.default_rng(0).normal(0, 0.3, m.nq)
    d.qpos[:4] /= np.linalg.norm(d.qpos[:4])
    mujoco.mj_forward(m, d)
    b = m.body("wrist").id
    term, env, ent = make(E=1, max_force_n=30.0)
    ent.find_bodies = lambda names, preserve_order=True: ([0, 0], list(names))
    term.body_ids = [0, 0]
    term.offsets = torch.tensor([[0.18, -0.025, 0.0]] * 2)
    ent.data = SimpleNamespace(body_link_pos_w=torch.tensor(d.xpos[b]).float().expand(1, 1, 3),
                               body_link_quat_w=torch.tensor(d.xquat[b]).float().expand(1, 1, 4),
                               body_com_pos_w=torch.tensor(d.xipos[b]).float().expand(1, 1, 3))
    f = np.array([3.0, -7.0, 5.0])
    term.force_w = torch.tensor(np.stack([f, np.zeros(3)]))[None].float()  # hand 0 pushed, hand 1 idle
    torque = term.torque_about_com()[0, 0].double().numpy()
    site = d.site_xpos[m.site("point").id]
    np.testing.assert_allclose(site, term.asset.data.body_link_pos_w[0, 0].numpy()
                               + quat_apply(torch.tensor(d.xquat[b]).float(), term.offsets[0]).numpy(), atol=1e-6)
    want = np.zeros(m.nv)
    mujoco.mj_applyFT(m, d, f, np.zeros(3), site, b, want)  # a pure force at the site

    def qacc(xfrc: np.ndarray, qfrc: np.ndarray) -> np.ndarray:  # MuJoCo's own dynamics
        d.xfrc_applied[:] = 0.0
        d.xfrc_applied[b] = xfrc
        d.qfrc_applied[:] = qfrc
        mujoco.mj_forward(m, d)
        return d.qacc.copy()

    ref = qacc(np.zeros(6), want)
    np.testing.assert_allclose(qacc(np.concatenate([f, torque]), np.zeros(m.nv)), ref, rtol=1e-4, atol=1e-3)
    old = np.cross(site - d.xpos[b], f)  # lever from the frame origin (the bug)
    assert np.abs(qacc(np.concatenate([f, old]), np.zeros(m.nv)) - ref).max() > 1.0
