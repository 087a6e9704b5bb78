"""The simulated G1: model (``g1``), physics backend (``physics``), control loop (``loop``), rendering (``render``).

Re-exports the old ``chip_vla.runtime.sim`` module's names (it is :mod:`.physics` now).
"""

from chip_vla.runtime.sim.physics import BaseAssistConfig, G1Sim, SimulationError

__all__ = ["BaseAssistConfig", "G1Sim", "SimulationError"]
