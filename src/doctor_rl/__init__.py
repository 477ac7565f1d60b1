"""doctor-rl: return-controllable offline RL with Doctor (Double Check My Desired Return).

``import doctor_rl`` stays light: Gymnasium, Minari, torch and the optional
libraries are imported by the modules that use them.
"""

from typing import Any

from doctor_rl._version import __version__

__all__ = ["__version__", "load"]


def load(path: Any, device: str = "cpu") -> Any:
    """Load a trained agent from a run folder (see :class:`doctor_rl.agent.Agent`)."""
    from doctor_rl.agent import Agent

    return Agent.load(path, device)
