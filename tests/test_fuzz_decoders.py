"""Property-based fuzzing of every decoder of untrusted input: mapping YAML, task TOML, SONIC planner
messages, the policy server's msgpack codec, GR00T replies and DDS LowState samples. Any input gives a
valid result or the package's own error (a one-line ChipVlaError subclass), never another exception or a
hang. ``CHIP_VLA_FUZZ_EXAMPLES`` sets the examples per decoder (default 200; bench/faults.py runs 2,000)."""

from __future__ import annotations

import os

import pytest
from fuzz_targets import targets
from hypothesis import HealthCheck, given, settings

from chip_vla.errors import ChipVlaError

EXAMPLES = int(os.environ.get("CHIP_VLA_FUZZ_EXAMPLES", "200"))
TARGETS = targets()


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_decoder_gives_a_result_or_its_own_error(name: str) -> None:
    target = TARGETS[name]
    assert issubclass(target.allowed, ChipVlaError)
    seen = {"ok": 0, "refused": 0}

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(target.strategy)
    def run(x: object) -> None:
        seen[target.check(x)] += 1

    run()
    assert seen["refused"] > 0  # the strategy reaches the refusals
    if name not in ("dds_lowstate",):  # random LowState bytes of the right size decode (with a bad CRC)
        assert seen["ok"] + seen["refused"] >= min(EXAMPLES, 50)
