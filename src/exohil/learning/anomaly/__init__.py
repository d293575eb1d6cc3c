"""The conflict detector (paper section V): windows of interaction torque and joint angle /
gait phase, a VAE whose reconstruction error is the anomaly score s, its streaming scorer,
the non-learned baselines, the encoder-driven gait phase and the synthetic stand-in
recordings.
"""

_LAZY = {
    "INPUTS": "exohil.learning.anomaly._detector",
    "TORQUE_SOURCES": "exohil.learning.anomaly._detector",
    "CHANNEL_WEIGHTINGS": "exohil.learning.anomaly._detector",
    "MODEL_FORMAT": "exohil.learning.anomaly._detector",
    "MODEL_FORMAT_VERSION": "exohil.learning.anomaly._detector",
    "QUANTILE_LEVELS": "exohil.learning.anomaly._detector",
    "MIN_CALIBRATION_WINDOWS": "exohil.learning.anomaly._detector",
    "TEMPLATES": "exohil.learning.anomaly._detector",
    "TEMPLATE_STD_FLOOR_NM": "exohil.learning.anomaly._detector",
    "TEMPLATE_STD_FLOOR_RAD": "exohil.learning.anomaly._detector",
    "WindowSpec": "exohil.learning.anomaly._detector",
    "PhaseTemplate": "exohil.learning.anomaly._detector",
    "fit_template": "exohil.learning.anomaly._detector",
    "phase_bins": "exohil.learning.anomaly._detector",
    "build_features": "exohil.learning.anomaly._detector",
    "make_windows": "exohil.learning.anomaly._detector",
    "window_labels": "exohil.learning.anomaly._detector",
    "window_end_index": "exohil.learning.anomaly._detector",
    "VAEDetector": "exohil.learning.anomaly._detector",
    "PCADetector": "exohil.learning.anomaly._detector",
    "IsolationForestDetector": "exohil.learning.anomaly._detector",
    "StreamingScorer": "exohil.learning.anomaly._detector",
    "load_detector": "exohil.learning.anomaly._detector",
    "EncoderPhase": "exohil.learning.anomaly.phase",
    "oscillator_phase": "exohil.learning.anomaly.phase",
    "SCENARIOS": "exohil.learning.anomaly.synthetic",
    "SEVERITIES": "exohil.learning.anomaly.synthetic",
    "synth_wearer": "exohil.learning.anomaly.synthetic",
    "synth_recording": "exohil.learning.anomaly.synthetic",
}


def __getattr__(name):
    # torch, botorch and scikit-learn load on first use of a name
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))


__all__ = list(_LAZY)
