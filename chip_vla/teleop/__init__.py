"""Teleoperation in sim: drive the compliant G1 from a terminal keyboard or a VR / external ZMQ stream.

The operator edits one command state (:mod:`.operator`): 3-point targets in the root frame, per-hand
compliance 1/k, hand closure and base commands; :mod:`.session` steps a task's
:class:`~chip_vla.tasks.env.TaskEnv` at 20 Hz with that state as the 35-float action and records
episodes through the data layer (LeRobot v3.0, the features of ``chip-vla collect``).

Modules (one concept each):

* :mod:`.errors` — the exception root and its subclasses;
* :mod:`.keymap` — the key map as data (key -> command);
* :mod:`.keyboard` — raw key reading from a terminal (works through a pseudo-terminal);
* :mod:`.operator` — the operator's command state and what each command does to it;
* :mod:`.sonic_message` — SONIC's planner-message wire layout (packed, JSON, msgpack), validated;
* :mod:`.stream` — the ZMQ SUB/PULL receiver and the message -> command mapping;
* :mod:`.recording` — opening a dataset to record into (never over another dataset);
* :mod:`.episodes` — the session's episodes: next seed, recording, per-episode preview, counts;
* :mod:`.preview` — the mp4 / rerun preview written while recording;
* :mod:`.session` — the 20 Hz teleop loop; :mod:`.cli_teleop` — ``chip-vla teleop``.

See ``docs/teleop.md``.
"""
