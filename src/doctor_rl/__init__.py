"""doctor-rl: return-controllable offline RL with Doctor (Double Check My Desired Return).

``import doctor_rl`` stays light: Gymnasium, Minari, torch and the optional
libraries are imported by the modules that use them.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
