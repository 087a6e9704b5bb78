"""CHIP hindsight-perturbation training of the compliant controller itself (paper §Method, Appendix).

Modules, one idea each:

* :mod:`~chip_vla.chip.perturbation` — the trapezoid end-effector force schedule and the compliance
  command sampler;
* :mod:`~chip_vla.chip.hindsight` — the hindsight goal ``g - (1/k) f`` in the root frame, and the
  deployment target damper;
* :mod:`~chip_vla.chip.upper_body` — the fixed-base G1 upper body (waist + arms) with SONIC's gains;
* :mod:`~chip_vla.chip.reference` — smooth random upper-body reference motions (the "motion data");
* :mod:`~chip_vla.chip.env` — batched plain-MuJoCo fixed-base G1 upper body (waist + arms), observations
  in the runtime's SONIC layout, rewards on the unmodified reference;
* :mod:`~chip_vla.chip.ppo` / :mod:`~chip_vla.chip.train` — PPO with a privileged critic, resumable;
* :mod:`~chip_vla.chip.oracle` — the analytic Hooke oracle (IK + force feed-forward through SONIC's PD):
  the bench's ceiling and the distillation teacher;
* :mod:`~chip_vla.chip.distill` — the supervised start: DAgger from the oracle (a departure from the paper);
* :mod:`~chip_vla.chip.export` — ONNX in the learned-controller layout;
* :mod:`~chip_vla.chip.evaluate` — Hooke slope and tracking error through the runtime's learned controller;
* :mod:`~chip_vla.chip.curves` — the learning-curve figure of several runs;
* :mod:`~chip_vla.chip.mjlab_task` — the recipe's terms as an mjlab task config for the full G1 (GPU scale).
"""
