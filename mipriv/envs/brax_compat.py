"""Keeps brax 0.14's physics pipelines working with newer MuJoCo releases.

brax's ``generalized``, ``positional`` and ``spring`` pipelines call
``brax.io.mjcf.validate_model`` on every ``init``. That check reads ``MjModel.geom_solmix``, which
MuJoCo 4.1 removed: the contact-parameter mixing rule became one global option, ``opt.solmix``
(``average`` by default, or ``series``). Unpatched, any env on those backends fails at reset with
``AttributeError: 'MjModel' object has no attribute 'geom_solmix'`` (mjx is unaffected).
"""

from __future__ import annotations

import mujoco
import numpy as np
from brax.io import mjcf


class _UniformSolmixView:
    """``mj`` as brax's check expects it: every attribute of ``mj``, plus a uniform ``geom_solmix``."""

    def __init__(self, mj: mujoco.MjModel):
        self._mj = mj
        self.geom_solmix = np.ones(mj.ngeom)

    def __getattr__(self, name):
        return getattr(self._mj, name)


def install_validate_model_shim() -> None:
    """Make ``brax.io.mjcf.validate_model`` accept models of MuJoCo >= 4.1 (no ``geom_solmix``).

    brax's check asks that all geoms share one mixing weight. Without per-geom weights that holds
    trivially under the ``average`` rule, so the original check runs on a view of the model with
    uniform weights; ``opt.solmix = series``, which brax's contact model does not implement, is
    rejected as brax rejects unsupported options. No-op on older MuJoCo; installing twice is harmless.
    Installed by :mod:`mipriv.envs.robotics` on import; call it before building Brax's own envs elsewhere.
    """
    if getattr(mjcf.validate_model, "_mipriv_shim", False):
        return
    original = mjcf.validate_model

    def validate_model(mj: mujoco.MjModel) -> None:
        if hasattr(mj, "geom_solmix"):
            return original(mj)
        if int(mj.opt.solmix) == int(mujoco.mjtSolMix.mjSOLMIX_SERIES):
            raise NotImplementedError("option solmix='series' is not supported by brax's pipelines.")
        return original(_UniformSolmixView(mj))

    validate_model._mipriv_shim = True
    mjcf.validate_model = validate_model
