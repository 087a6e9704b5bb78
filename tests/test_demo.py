"""The compliance demo (``chip-vla demo``): a tiny run of the library function, its outputs checked."""

from __future__ import annotations

import chip_vla  # noqa: F401, I001 - sets MUJOCO_GL=egl before mujoco is imported

# isort: split
import json

import numpy as np
import pytest

from chip_vla.app.compliance_demo import DemoConfig, run_compliance_demo
from chip_vla.app.compliance_report import format_summary

TINY = DemoConfig(hands=("left", "right"), compliances=(0.0, 0.02), forces=(5.0,), signs=(1, -1),
                  settle_s=0.6, push_s=1.2, avg_s=0.3, recover_s=0.2, video_pushes=1, fps=10.0,
                  scene_size=(120, 160), log_hz=25.0, workers=1)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    summary = run_compliance_demo(out, TINY, progress=False)
    return out, summary


def test_outputs_exist_and_summary_is_printed(demo):
    out, s = demo
    for name in ("hooke.png", "compliance_demo.mp4", "compliance_demo.rrd", "results.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert not list(out.glob(".segment_*")), "per-hand video segments must be cleaned up"
    text = format_summary(s)
    assert "base assist 'hold'" in text and "right" in text and "left" in text


def test_results_json_points_follow_hookes_law(demo):
    out, _ = demo
    r = json.loads((out / "results.json").read_text())
    pts = r["points"]
    assert len(pts) == len(TINY.trials()) * len(TINY.hands) == 8
    assert {p["hand"] for p in pts} == {"left", "right"}
    for p in pts:
        assert p["assists"]["base_assist"] == "hold"
        assert not p["excluded"], p
        if p["compliance"] > 0:
            # displacement along the push follows the force's sign, and roughly its size
            assert np.sign(p["disp_axis"]) == np.sign(p["force_axis"]) == np.sign(p["force_nominal"])
            pred = p["compliance"] * abs(p["force_nominal"])
            assert abs(p["disp_along_signed"] - p["compliance"] * p["force_nominal"]) < 0.3 * pred
        else:
            assert np.linalg.norm(p["displacement"]) < 0.01  # stiff mode
    fits = {(x["hand"], x["compliance"]): x for x in r["per_compliance"]}
    for hand in ("left", "right"):
        assert fits[(hand, 0.02)]["fit_compliance"] == pytest.approx(0.02, rel=0.3)
        assert fits[(hand, 0.02)]["signs_follow_force"] is True
        assert abs(fits[(hand, 0.0)]["fit_compliance"]) < 0.002
    assert r["assists"]["base_assist"] == "hold"
    assert r["config"]["compliances"] == [0.0, 0.02]
    assert r["video_frames"] > 0


def test_png_is_a_plot(demo):
    from PIL import Image

    out, _ = demo
    raw = (out / "hooke.png").read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    img = np.asarray(Image.open(out / "hooke.png").convert("RGB"))
    assert img.shape[0] > 200 and img.shape[1] > 400
    assert img.std() > 10  # not a blank canvas


def test_mp4_decodes_with_the_expected_frames(demo):
    import av

    out, s = demo
    with av.open(str(out / "compliance_demo.mp4")) as c:
        stream = c.streams.video[0]
        assert float(stream.average_rate) == pytest.approx(TINY.fps)
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    # one rendered push per hand: lead + push + recover at TINY.fps
    per_push = (min(TINY.settle_s, TINY.video_lead_s) + TINY.push_s + TINY.recover_s) * TINY.fps
    assert len(frames) == s["video_frames"]
    assert len(frames) == pytest.approx(2 * per_push, abs=4)
    h, w = frames[0].shape[:2]
    assert h == TINY.scene_size[0] and w > TINY.scene_size[1]  # scene + eye column
    assert np.mean([f.std() for f in frames]) > 10


def test_rrd_holds_time_series_and_images(demo):
    from rerun.experimental import RrdReader

    out, _ = demo
    assert (out / "compliance_demo.rrd").read_bytes()[:4] == b"RRF2"
    schema = RrdReader(str(out / "compliance_demo.rrd")).store().schema()
    paths = set(schema.entity_paths())
    for hand in ("left", "right"):
        for e in ("compliance_1_over_k", "force_world/x", "wrist_pos_root/pushed/x", "hooke/disp_along_force",
                  "camera/scene", "camera/left", "camera/right"):
            assert f"/{hand}/{e}" in paths, (hand, e, sorted(paths))
    assert "sim_time" in str(schema.index_columns())


def test_config_rejects_bad_input():
    with pytest.raises(ValueError, match="hands"):
        DemoConfig(hands=("middle",))
    with pytest.raises(ValueError, match="compliances"):
        DemoConfig(compliances=(0.2,))
    with pytest.raises(ValueError, match="axis"):
        DemoConfig(axis="w")
    # only pairs with (1/k)|f| <= 0.1 m are pushed; the video picks the largest +force per 1/k
    cfg = DemoConfig()
    assert all(c * abs(f) <= 0.1 + 1e-9 for c, f in cfg.trials())
    assert (0.05, 2.0) in cfg.trials() and (0.05, 5.0) not in cfg.trials()
    picked = sorted(cfg.trials()[i] for i in cfg.video_trials())
    assert picked == [(0.0, 20.0), (0.01, 10.0), (0.02, 5.0), (0.05, 2.0)]


def test_cli_registry_contract():
    from chip_vla.app import cli_demo
    from chip_vla.app.cli import build_parser

    assert cli_demo.HELP and cli_demo.__doc__.splitlines()[0]
    args = build_parser(only="compliance-demo").parse_args(["compliance-demo", "--out", "x", "--forces", "2,5",
                                                                "--hands", "right"])
    assert args.out == "x" and args.forces == (2.0, 5.0) and args.hands == "right"
    assert args._run is cli_demo.run


def test_learned_controller_pushed_beside_the_model_based_reference(demo, tmp_path):
    """--controller learned: the hybrid (bench/chip_policies/chip.onnx) is pushed; --reference overlays a run."""
    from dataclasses import replace
    from pathlib import Path

    from chip_vla.runtime.control.factory import ControllerChoice

    onnx = Path(__file__).resolve().parent.parent / "bench" / "chip_policies" / "chip.onnx"
    out, ref = demo
    cfg = replace(TINY, hands=("right",), compliances=(0.02,), signs=(1,), video=False,
                  controller=ControllerChoice("learned", str(onnx)))
    s = run_compliance_demo(tmp_path, cfg, progress=False, reference=out / "results.json")
    assert s["controller"] == f"learned:{onnx}" and ref["controller"] == "model"
    assert json.loads((tmp_path / "results.json").read_text())["config"]["controller"]["kind"] == "learned"
    pts = s["points"]
    assert len(pts) == 1 and pts[0]["hand"] == "right" and np.isfinite(pts[0]["disp_along_signed"])
    assert (tmp_path / "hooke.png").stat().st_size > 10_000
