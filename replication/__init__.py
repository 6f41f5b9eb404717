"""Replication of Zou, Jin, Xiong: Dyna-style learning with a macroscopic model for platooning.

Importing the package registers the Gymnasium environment ``replication/Platoon-v0``
(a string entry point: nothing is simulated or imported from SUMO at import time).
"""

from __future__ import annotations

__version__ = "0.1.0"


def _register() -> None:
    import gymnasium

    if "replication/Platoon-v0" not in gymnasium.registry:
        gymnasium.register(id="replication/Platoon-v0",
                           entry_point="replication.sim.env:PlatoonEnv")


_register()

__all__ = ["evaluate_controller"]


def __getattr__(name: str):
    """``replication.evaluate_controller`` (docs/benchmark.md), imported on first use only."""
    if name == "evaluate_controller":
        from replication.pipeline.benchmark import evaluate_controller

        return evaluate_controller
    raise AttributeError(f"module 'replication' has no attribute {name!r}")
