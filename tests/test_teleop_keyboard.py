"""Keyboard teleop through a pseudo-terminal: a scripted key sequence, checked in the recorded dataset."""

from __future__ import annotations

import io
import json
import os
import pty
import select

import numpy as np
import pytest

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.teleop.keyboard import TerminalKeys, parse_keys
from chip_vla.teleop.keymap import default_keymap


def test_parse_keys_names_and_split_escape():
    keys, rest = parse_keys(b"w\x1b[A\r\x7f\t \x1b")
    assert keys == ["w", "up", "enter", "backspace", "tab", "space", "esc"] and rest == b""
    keys, rest = parse_keys(b"a\x1b[")  # an arrow key split across two reads
    assert keys == ["a"] and rest == b"\x1b["
    keys, rest = parse_keys(rest + b"D")
    assert keys == ["left"] and rest == b""
    assert parse_keys(b"\x1b[15~")[0] == ["esc-[15~"]  # F5: reported as an (unknown) key name


def test_default_keymap_binds_sonic_compliance_keys():
    km = default_keymap()
    assert km.key_for("compliance", (0, +1)) == "g" and km.key_for("compliance", (0, -1)) == "h"
    assert km.key_for("compliance", (1, +1)) == "b" and km.key_for("compliance", (1, -1)) == "v"
    assert "| `enter` |" in km.markdown()


def _press(master: int, slave: int, data: bytes) -> None:
    """Type ``data`` on the terminal and wait until the session's side can read it."""
    os.write(master, data)
    ready, _, _ = select.select([slave], [], [], 5.0)
    assert ready, "the pseudo-terminal did not deliver the keys"


@pytest.fixture()
def pty_pair():
    master, slave = pty.openpty()
    yield master, slave
    os.close(master)
    os.close(slave)


def test_scripted_keys_through_a_pty_record_as_keyed(tmp_path, pty_pair):
    from chip_vla.data.reader import open_dataset
    from chip_vla.teleop.operator import TeleopConfig
    from chip_vla.teleop.session import SessionConfig, TeleopSession

    master, slave = pty_pair
    step_c = 0.005
    cfg = SessionConfig(task_id="box_lift", record_dir=tmp_path / "rec", image_size=(64, 64), realtime=False,
                        preview_every=5, teleop=TeleopConfig(pos_step_m=0.01, compliance_step=step_c))
    out = io.StringIO()
    with TerminalKeys(slave) as keys:
        s = TeleopSession(cfg, keys=keys, out=out)
        s.start()

        def press(data: bytes, ticks: int = 1) -> None:
            _press(master, slave, data)
            for _ in range(ticks):
                assert s.tick()

        s.tick()  # idle: nothing recorded
        press(b"\r", 2)  # enter: episode 0 starts from its seeded scene
        assert s.episode is not None and s.recorder.num_episodes == 0
        p_right0 = s.operator.targets.pos[2].copy()
        p_left0 = s.operator.targets.pos[1].copy()
        c0 = s.operator.compliance.copy()
        n_before_keys = 2  # frames recorded before the first move key
        press(b"www", 2)  # right wrist (selected by default) +3 cm along root x
        press(b"2dd", 2)  # select the left wrist, -2 cm along root y
        press(b"bb", 2)  # right 1/k up two steps
        press(b"h", 2)  # left 1/k down one step
        press(b"\x1b[A", 2)  # up arrow: walk forward 0.1 m/s
        press(b"0", 2)  # stop
        press(b"Q", 1)  # not in the map: reported, ignored
        for _ in range(6):
            assert s.tick()
        measured_right_x = s.obs.state[layout.STATE["right_wrist.pos"]][0]
        press(b"\r", 1)  # enter: stop and save episode 0
        assert s.recorder.num_episodes == 1 and s.episode is None
        press(b"\r", 3)  # episode 1 ...
        press(b"\x7f", 1)  # ... backspace: discarded
        _press(master, slave, b"\x1b")  # esc: quit
        assert not s.tick()
        summary = s.run()  # already quit: closes the session (stats, previews)

    assert summary.episodes_saved == 1 and summary.episodes_discarded == 1 and summary.unknown_keys == 1
    assert any("unknown key 'Q'" in m for m in s.messages)

    r = open_dataset(tmp_path / "rec")
    assert len(r.episodes) == 1
    a = r.read_columns(r.episodes[0], [C.ACTION])[C.ACTION].astype(np.float64)
    assert len(a) == 2 + 2 * 6 + 1 + 6
    rx = a[:, layout.ACTION["right_wrist.pos"]][:, 0]
    ly = a[:, layout.ACTION["left_wrist.pos"]][:, 1]
    np.testing.assert_allclose(rx[:n_before_keys], p_right0[0], atol=1e-6)
    np.testing.assert_allclose(rx[n_before_keys:], p_right0[0] + 0.03, atol=1e-6)  # moved as keyed
    np.testing.assert_allclose(ly[:n_before_keys + 2], p_left0[1], atol=1e-6)
    np.testing.assert_allclose(ly[n_before_keys + 2:], p_left0[1] - 0.02, atol=1e-6)
    # the compliance steps are in the action stream, at the frames they were keyed
    cl, cr = a[:, 27], a[:, 28]
    k_b, k_h = n_before_keys + 4, n_before_keys + 6
    np.testing.assert_allclose(cr[:k_b], c0[1], atol=1e-7)
    np.testing.assert_allclose(cr[k_b:], c0[1] + 2 * step_c, atol=1e-7)
    np.testing.assert_allclose(cl[:k_h], c0[0], atol=1e-7)
    np.testing.assert_allclose(cl[k_h:], c0[0] - step_c, atol=1e-7)
    vx = a[:, layout.ACTION["base.vx"]][:, 0]
    k_up = n_before_keys + 8
    assert np.all(vx[:k_up] == 0) and np.allclose(vx[k_up:k_up + 2], 0.1) and np.all(vx[k_up + 2:] == 0)
    # the robot's wrist followed the keyed target (stiff-ish box_lift hand: within a centimetre)
    assert abs(measured_right_x - (p_right0[0] + 0.03)) < 0.01
    meta = json.loads((tmp_path / "rec/meta/chip_vla.json").read_text())
    ep = meta["episodes"][0]
    assert ep["success"] is False and ep["info"]["ended_by"] == "operator" and ep["seed"] == 0
    assert meta["failures_dropped"] == 1  # the discarded attempt left nothing but its count
    assert len(summary.previews) == 1 and os.path.getsize(summary.previews[0]) > 0
    assert len(list((tmp_path / "rec.preview").glob("*.mp4"))) == 1  # the discarded one's preview is gone


def test_cli_in_a_terminal_reports_unknown_keys_and_quits(pty_pair):
    import subprocess
    import sys
    import time

    master, slave = pty_pair
    p = subprocess.Popen([sys.executable, "-m", "chip_vla.app.cli", "teleop", "--task", "box_lift", "--fast"],
                         stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    out = b""

    def wait_for(text: bytes, limit_s: float = 120.0) -> None:  # a guard against a hang, not a timing check
        nonlocal out
        t_end = time.monotonic() + limit_s
        while text not in out:
            assert time.monotonic() < t_end and p.poll() is None, f"no {text!r} in the output:\n{out[-2000:]!r}"
            if select.select([master], [], [], 0.5)[0]:
                out += os.read(master, 65536)

    try:
        wait_for(b"press enter to start an episode")
        os.write(master, b"Q")
        wait_for(b"unknown key 'Q' (ignored)")
        os.write(master, b"\x1b")
        wait_for(b'"episodes_saved": 0')
        assert p.wait(timeout=60) == 0
    finally:
        if p.poll() is None:
            p.kill()
    assert b"1/k L 0.020 R 0.020" in out  # the status line shows the task's compliance
