"""Studies: the one package that wires the simulator, the controller and the learned modules
together to measure a claim.

- :mod:`~exohil.studies.session`: a simulated session in a mode (the controller built by
  :func:`~exohil.studies.session.controller_for`, the closed-loop metrics);
- :mod:`~exohil.studies.control`: the controller's studies (the SEA testbed, sweeps, the
  per-wearer table, the fault fallback, the Fig. 12 holding run, the diagnosis);
- :mod:`~exohil.studies.anomaly`, :mod:`~exohil.studies.translator`,
  :mod:`~exohil.studies.hil`: the benchmarks of the learned modules (the HIL one with its
  surrogate and closed-loop evaluators and the personalisation session);
- :mod:`~exohil.studies.evaluation`: the evaluation by mode (Figs. 14, 16);
- :mod:`~exohil.studies.demo`: the demo pipeline.

Figures are drawn by :mod:`exohil.report`; a study that makes figures takes a ``draw``
callable (see :mod:`exohil.studies.figures`) and hands it the data to draw.
"""
