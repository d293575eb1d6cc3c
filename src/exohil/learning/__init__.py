"""The learned modules, one subpackage each: :mod:`~exohil.learning.anomaly` (the VAE conflict
detector), :mod:`~exohil.learning.translator` (the MLP task translator) and
:mod:`~exohil.learning.bayesopt` (human-in-the-loop Bayesian optimisation).

They take data and costs; none of them imports the simulator, the controller or the runtime.
Heavy dependencies (torch, botorch) load on first use of a name, so importing
``exohil.learning`` stays cheap.
"""

from exohil.learning import anomaly, bayesopt, translator

__all__ = ["anomaly", "bayesopt", "translator"]
