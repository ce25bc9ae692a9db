"""enac-jax: computed-torque control plus a fuzzy-neural compensator trained by the Episodic
Natural Actor-Critic, for the 36-DOF MEXONE humanoid on MuJoCo MJX.

Public API (see README): ``from enac_jax import dynamics, zmp, fuzzy, enac``.

Layout (imports point one way: ``cli`` → ``studies`` → ``run`` → ``learn`` / ``biped`` →
``dynamics``, ``config``, ``distributed``):

* ``biped``: the robot (``robot``), the walking pattern (``gait``), the ZMP of eq. (2) (``zmp``),
  the computed-torque controller (``controller``) and the episode as pure functions over
  ``EnvParams`` (``episode``);
* ``learn``: the fuzzy ACTOR and Table 1 reward (``fuzzy``), the SAM policy (``policy``), ENAC
  (``enac``) and the other learners (``baselines``);
* ``run``: the jitted update (``trainer``), checkpoints, the training loop, evaluation;
* ``studies``: the learner comparison (``compare``), generalisation (``generalise``);
* ``report``: figures (``figures``), the video of an episode (``video``), the HTML page of a
  run (``page``).
"""
import importlib

__version__ = "0.1.0"
# public name -> module (imported lazily: importing the package stays cheap)
_MODULES = {
    "config": "config", "dynamics": "dynamics", "distributed": "distributed",
    "robot": "biped.robot", "gait": "biped.gait", "zmp": "biped.zmp",
    "controller": "biped.controller", "episode": "biped.episode",
    "fuzzy": "learn.fuzzy", "policy": "learn.policy", "enac": "learn.enac",
    "baselines": "learn.baselines",
}
__all__ = sorted(_MODULES)


def __getattr__(name):
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{_MODULES[name]}")
    raise AttributeError(name)
