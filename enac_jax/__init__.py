"""enac-jax: computed-torque control plus a fuzzy-neural compensator trained by the Episodic
Natural Actor-Critic, for the 36-DOF MEXONE humanoid on MuJoCo MJX.

Public API (see README): ``from enac_jax import dynamics, zmp, fuzzy, enac``.
"""
import importlib

__version__ = "0.1.0"
__all__ = ["config", "dynamics", "zmp", "fuzzy", "policy", "enac", "robot", "gait",
           "controller", "env", "train", "evaluate", "plots"]


def __getattr__(name):  # lazy submodules: importing the package stays cheap
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(name)
