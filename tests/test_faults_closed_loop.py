"""Closed-loop fault injection (bench/faults.py scenarios, shortened): the runner holds through a dead
policy server and a NaN state, the robot does not fall, the record says what happened; DDS command loss
on the loopback robot trips no watchdog."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import faults  # noqa: E402
from fault_soak import soak  # noqa: E402


def test_server_death_is_held_through_and_recovered() -> None:
    r = faults.run_scenario(faults.Scenario("server_death", sim_s=8.5, hook=faults._death), seed=1000)
    assert r["crashed"] is None and not r["fell"] and r["survived"], r
    assert r["max_contact_force_n"] < r["break_limit_n"]
    assert r["runner_errors"] >= 10  # ~3 s of failed queries at 20 Hz, held, counted
    assert any("server stopped" in e for e in r["record"]) and any("server restarted" in e for e in r["record"])
    assert r["expert_calls"] > int(4.0 * 20) + 10  # the policy drove the robot again after the restart


def test_nan_state_is_refused_by_the_server_and_held() -> None:
    r = faults.run_scenario(faults.Scenario("nan_state", sim_s=6.5, hook=faults._nan_state), seed=1001)
    assert r["survived"] and not r["fell"], r
    assert 10 <= r["runner_errors"] <= 30  # the 1 s window (20 queries), nothing else
    assert any("state" in e and ("nan" in e.lower() or "finite" in e.lower()) for e in r["record"]), r["record"]


@pytest.mark.parametrize("drop", [0.2])
def test_dds_command_loss_trips_no_watchdog(drop: float) -> None:
    r = soak(4.0, drop=drop, warmup_s=2.0, watchdog_s=0.5)  # logic, not timing, on a loaded machine
    assert r["ended_by"] == "duration" and r["watchdog_trips"] == 0, r
    assert r["cmds_dropped"] > 0 and r["cmds_applied"] > r["cmds_dropped"]
