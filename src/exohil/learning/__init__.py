"""The learned modules: conflict detector (VAE), task translator (MLP), HIL optimisation.

Heavy dependencies (torch, botorch) load on first use of a name, so importing
``exohil.learning`` stays cheap.
"""

_LAZY = {
    "VAEDetector": "exohil.learning.anomaly",
    "StreamingScorer": "exohil.learning.anomaly",
    "WindowSpec": "exohil.learning.anomaly",
    "PhaseTemplate": "exohil.learning.anomaly",
    "fit_template": "exohil.learning.anomaly",
    "load_detector": "exohil.learning.anomaly",
    "TaskTranslator": "exohil.learning.translator",
    "train_translators": "exohil.learning.translator",
    "load_translators": "exohil.learning.translator",
    "save_translators": "exohil.learning.translator",
    "translate_walking": "exohil.learning.translator",
    "HILBayesOpt": "exohil.learning.bayesopt",
    "make_optimizer": "exohil.learning.optimizers",
    "hil_cost": "exohil.learning.hil_cost",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'exohil.learning' has no attribute {name!r}")


__all__ = list(_LAZY)
