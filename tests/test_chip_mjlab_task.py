"""The mjlab task's CHIP perturbation term (torch) against a stub entity: ranges, trapezoid, compliance modes,
the wrench written at the wrist 3-point points. The full mjlab env is smoke-tested by
``python -m chip_vla.chip.mjlab_task`` (warp kernels compile for minutes on CPU: not a unit test)."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from chip_vla.chip.mjlab_task import WRIST_OFFSETS, chip_perturbation, quat_apply


class StubEntity:
    def __init__(self, E: int) -> None:
        self.E = E
        self.data = SimpleNamespace(body_link_quat_w=torch.tensor([1.0, 0, 0, 0]).repeat(E, 8, 1))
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
    assert float(mags.max()) <= 40.0 + 1e-5 and float(peaks.max()) <= 40.0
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
