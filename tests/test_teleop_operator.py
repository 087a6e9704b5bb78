"""The operator's command state: what each key does to the 35-float action (no sim needed)."""

from __future__ import annotations

import numpy as np
import pytest

from chip_vla import layout
from chip_vla.rotations import axis_angle_to_matrix, rotation_angle
from chip_vla.runtime.control.types import BaseCommand, ControlInput, ThreePoint
from chip_vla.teleop.keymap import default_keymap
from chip_vla.teleop.operator import OperatorState, TeleopConfig


def _state(**cfg) -> OperatorState:
    rot = np.stack([np.eye(3), axis_angle_to_matrix(np.array([0.0, 0.3, 0.0])), np.eye(3)])
    return OperatorState(targets=ThreePoint(np.array([[0.0, 0, 0.4], [0.3, 0.2, 0.0], [0.3, -0.2, 0.0]]), rot),
                         compliance=np.array([0.001, 0.05]), hands=np.zeros(2), base=BaseCommand(height=0.74),
                         config=TeleopConfig(**cfg))


def _keys(st: OperatorState, keys: str | list[str]) -> list[str]:
    km = default_keymap()
    return [st.apply(km.lookup(k)) for k in keys]


def test_rotation_keys_turn_about_the_root_axes():
    st = _state(rot_step_deg=5.0)
    R0 = st.targets.rot[1].copy()
    _keys(st, "2" + "j" * 18)  # left wrist, 18 x 5 deg about root z
    expected = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2])) @ R0
    np.testing.assert_allclose(st.targets.rot[1], expected, atol=1e-9)
    _keys(st, "l" * 18 + "u" * 3 + "o" * 3)  # back again, and roll there and back
    assert rotation_angle(st.targets.rot[1], R0) == pytest.approx(0.0, abs=1e-7)
    # the action's rot6d is the first two rows of R and decodes back
    a = st.to_action()
    ci = ControlInput.from_action(a)
    np.testing.assert_allclose(ci.targets.rot, st.targets.rot, atol=1e-9)


def test_moves_compliance_hands_and_base_are_clamped_to_their_ranges():
    st = _state(pos_step_m=0.01, compliance_step=0.005)
    msgs = _keys(st, "3wwwfaa")
    np.testing.assert_allclose(st.targets.pos[2], [0.33, -0.18, -0.01], atol=1e-12)
    assert msgs[1] == "right_wrist +x -> (0.310, -0.200, 0.000) m"
    _keys(st, "h" * 3 + "b" * 4)  # left already near stiff, right at the softest
    assert st.compliance.tolist() == [0.0, 0.05]
    _keys(st, "gg")
    assert st.compliance[0] == pytest.approx(0.01)
    assert _keys(st, ["1", "space"])[-1].startswith("the head has no hand")
    _keys(st, ["2", "space", "3", "c", "c", "c", "c", "c"])
    assert st.hands.tolist() == [1.0, 1.0]
    _keys(st, ["up"] * 9 + ["left"] * 9 + ["n"] + ["-"] * 20)
    b = st.base
    assert (b.vx, b.vy, b.yaw_rate, b.height) == (0.6, 0.1, 1.0, 0.5)  # planner limits
    _keys(st, "0")
    assert (st.base.vx, st.base.vy, st.base.yaw_rate) == (0.0, 0.0, 0.0) and st.base.height == 0.5
    a = st.to_action()
    assert a.shape == (layout.ACTION_DIM,) and a[layout.ACTION_COMPLIANCE].tolist() == [0.01, 0.05]


def test_session_commands_are_not_state_commands():
    with pytest.raises(ValueError, match="session command"):
        _state().apply(default_keymap().lookup("enter"))


def test_step_sizes_are_validated():
    with pytest.raises(ValueError, match="TeleopConfig.compliance_step"):
        TeleopConfig(compliance_step=0.2)
    with pytest.raises(ValueError, match="TeleopConfig.pos_step_m"):
        TeleopConfig(pos_step_m=float("nan"))
