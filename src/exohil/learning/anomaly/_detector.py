"""Conflict detection: a VAE on sliding windows of proprioceptive signals (paper section V).

Pipeline
--------
1. **Features** (:func:`build_features`): per control sample, the interaction torque from the
   spring deflection ``tau_spring = K (theta - q)`` of each joint (and/or the controller's
   disturbance-observer estimate ``tau_hat``, ``WindowSpec.torque``), the joint angle ``q`` and the
   gait phase encoded as ``(sin phase, cos phase)`` (so that 2 pi and 0 are neighbours). Which of
   them enter is the model's ``inputs``: ``"both"`` (torque + angle + phase, the paper's
   multimodal detector), ``"torque"`` (torque only) or ``"encoder"`` (angle + phase only).
2. **Windows** (:func:`make_windows`): the stream is averaged over blocks of
   ``decimation = sample_rate_hz / feature_rate_hz`` samples (anti-aliasing and fewer inputs),
   then cut into windows of ``window_s`` seconds every ``stride_s`` seconds, shape
   ``(n_windows, n_points, n_channels)``. Windows are aligned to the start of the stream, and the
   batch and streaming paths produce the same windows.
3. **Normalisation**: min-max per channel with the statistics of the training windows, stored in
   the model (the paper applies min-max normalisation before training).
4. **Score** (:class:`VAEDetector`): eq. (s), the mean squared reconstruction error of the
   window decoded from the posterior mean. Higher = more anomalous (note: the *opposite* sign of
   scikit-learn's ``score_samples`` convention for outlier detectors, because the paper's score s
   is a reconstruction error and the controller's w(s) expects it).

**Phase-template channels** (optional, ``WindowSpec.template``; the benchmark's and
training's default is ``"torque"``): each torque channel is replaced by its deviation from the
wearer's per-phase-bin normal template, eq. phase_template (:class:`PhaseTemplate`), a
departure from the paper's raw windows; :meth:`VAEDetector.calibrate_wearer_stream` learns a
new wearer's template.

**Per-wearer calibration** (optional, :meth:`VAEDetector.calibrate_wearer`): the score is
divided by its median over a few seconds of the new wearer's normal walking (a departure; the
paper's Figs. 7-8 are per participant).

Windows that contain NaN/inf get a NaN score and ``valid = False``; a stream shorter than one
window yields no score. The equations of the network (re-parameterisation, L_VAE with its KL
term) live in :mod:`exohil.learning.anomaly._vae`.

Departures from the paper (also in docs/decisions/index.md): the paper does not give the
window length, the network size or the sampling of the window; exohil uses 1 s windows
decimated to 50 Hz, an MLP 128-16-128, a KL weight of 0.1 (the paper: 1) and reports s as a
*mean* rather than a sum of squared errors.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from exohil.data import JOINTS
from exohil.errors import FormatError, ModelMismatchError, ParameterError
from exohil.learning.anomaly._vae import WEIGHT_NAMES, NumpyVAE, net_from_weights, train_vae
from exohil.storage import atomic_path

__all__ = [
    "INPUTS", "TORQUE_SOURCES", "CHANNEL_WEIGHTINGS", "MODEL_FORMAT", "MODEL_FORMAT_VERSION",
    "QUANTILE_LEVELS", "MIN_CALIBRATION_WINDOWS", "TEMPLATES", "TEMPLATE_STD_FLOOR_NM",
    "TEMPLATE_STD_FLOOR_RAD",
    "WindowSpec", "PhaseTemplate", "fit_template", "phase_bins", "build_features",
    "make_windows", "window_labels", "window_end_index",
    "VAEDetector", "PCADetector", "IsolationForestDetector", "StreamingScorer",
    "load_detector",
]

INPUTS: tuple[str, ...] = ("both", "torque", "encoder")
#: Where the interaction-torque channels come from: the spring deflection K (theta - q), the
#: controller's disturbance-observer estimate tau_hat (impedance modes), or both.
TORQUE_SOURCES: tuple[str, ...] = ("spring", "dob", "spring+dob")
CHANNEL_WEIGHTINGS: tuple[str, ...] = ("none", "residual")
#: Phase-template deviation channels (:class:`PhaseTemplate`): none (the paper's raw windows),
#: the torque channels, or the torque and the angle channels.
TEMPLATES: tuple[str, ...] = ("none", "torque", "torque+angle")
#: Floors of the per-phase-bin standard deviation of a template (N*m for torques, rad for
#: angles): a bin where normal walking hardly varies must not turn sensor noise into a conflict.
TEMPLATE_STD_FLOOR_NM = 0.3
TEMPLATE_STD_FLOOR_RAD = 0.01
_TWO_PI = 2.0 * math.pi
_SAVED_PARAMS = ("hidden", "latent", "epochs", "batch_size", "lr", "beta", "seed",
                 "validation_fraction", "channel_weighting", "score_pool_s")
#: Saved parameters that format-1 model files lack, with the value a format-1 model uses.
_PARAM_DEFAULTS_V1 = {"score_pool_s": None}
MODEL_FORMAT = "exohil-anomaly-vae"
#: 2 adds ``score_pool_s``; format-1 files are read and score with the plain window MSE
MODEL_FORMAT_VERSION = 2
_READABLE_FORMAT_VERSIONS = (1, 2)
QUANTILE_LEVELS: tuple[float, ...] = (0.5, 0.9, 0.95, 0.99, 0.999)
#: Fewest normal windows :meth:`VAEDetector.calibrate_wearer` accepts.
MIN_CALIBRATION_WINDOWS = 10


# --------------------------------------------------------------------------------------------
# Feature layout and windows
# --------------------------------------------------------------------------------------------
def _is_int(x: float, tol: float = 1e-9) -> bool:
    return abs(x - round(x)) <= tol * max(1.0, abs(x))


@dataclass(frozen=True)
class WindowSpec:
    """Feature layout and window geometry of a detector.

    Parameters
    ----------
    window_s : float
        Window length (s).
    stride_s : float
        Time between two scored windows (s); also the rate at which the streaming scorer emits.
    sample_rate_hz : float
        Rate of the incoming stream (the control rate).
    feature_rate_hz : float
        Rate inside a window after block averaging; ``sample_rate_hz / feature_rate_hz`` must be
        an integer, and ``window_s``, ``stride_s`` whole numbers of blocks.
    joints : tuple of str
        Joints whose torque / angle enter, names from :data:`exohil.data.JOINTS`.
    inputs : {"both", "torque", "encoder"}
    torque : {"spring", "dob", "spring+dob"}
        Source of the torque channels: the spring deflection torque ``tau_spring_<joint>``
        (default; a model file without this field reads as "spring"), the
        disturbance-observer estimate ``tau_hat_<joint>`` of an impedance controller, or both
        (spring channels first).
    template : {"none", "torque", "torque+angle"}
        ``"none"`` (default; the paper's raw windows): the channels are the raw signals.
        ``"torque"``: every torque channel is replaced by its phase-normalised deviation from
        the wearer's normal-walking template, ``dev_<name> = (x - T(bin)) / S(bin)``
        (:class:`PhaseTemplate`, eq. phase_template); ``"torque+angle"``: the angle
        channels too. The phase channels stay raw. A departure from the paper (see
        :class:`PhaseTemplate`); such a layout needs a template to build features or stream.
    template_bins : int
        Phase bins of the template (default 50, one per 2 % of the gait cycle).
    """

    window_s: float = 1.0
    stride_s: float = 0.1
    sample_rate_hz: float = 1000.0
    feature_rate_hz: float = 50.0
    joints: tuple[str, ...] = ("knee_l", "knee_r")
    inputs: str = "both"
    torque: str = "spring"
    template: str = "none"
    template_bins: int = 50

    def __post_init__(self):
        object.__setattr__(self, "joints", tuple(str(j) for j in self.joints))
        if self.template not in TEMPLATES:
            raise ParameterError(f"WindowSpec.template must be one of {TEMPLATES}, "
                                 f"got {self.template!r}")
        tb = self.template_bins
        if isinstance(tb, bool) or not isinstance(tb, (int, np.integer)) or tb < 1:
            raise ParameterError(f"WindowSpec.template_bins must be an integer >= 1, got {tb!r}")
        object.__setattr__(self, "template_bins", int(tb))
        for name in ("window_s", "stride_s", "sample_rate_hz", "feature_rate_hz"):
            v = float(getattr(self, name))
            object.__setattr__(self, name, v)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"WindowSpec.{name} must be finite and > 0, got {v}")
        if self.inputs not in INPUTS:
            raise ParameterError(f"WindowSpec.inputs must be one of {INPUTS}, "
                                 f"got {self.inputs!r}")
        if self.torque not in TORQUE_SOURCES:
            raise ParameterError(f"WindowSpec.torque must be one of {TORQUE_SOURCES}, "
                                 f"got {self.torque!r}")
        if not self.joints or len(set(self.joints)) != len(self.joints) or any(
                j not in JOINTS for j in self.joints):
            raise ParameterError(f"WindowSpec.joints must be distinct names from {JOINTS}, "
                                 f"got {self.joints}")
        dec = self.sample_rate_hz / self.feature_rate_hz
        if not _is_int(dec) or round(dec) < 1:
            raise ParameterError(
                f"sample_rate_hz / feature_rate_hz = {dec:g} must be a whole number >= 1",
                )
        for name in ("window_s", "stride_s"):
            blocks = getattr(self, name) * self.feature_rate_hz
            if not _is_int(blocks) or round(blocks) < 1:
                raise ParameterError(
                    f"WindowSpec.{name} = {getattr(self, name)} s is not a whole number of "
                    f"1/feature_rate_hz = {1 / self.feature_rate_hz:g} s blocks")
        if self.n_points < 2:
            raise ParameterError("a window needs at least 2 points: raise window_s or "
                                 "feature_rate_hz")

    @property
    def decimation(self) -> int:
        """Stream samples per block."""
        return int(round(self.sample_rate_hz / self.feature_rate_hz))

    @property
    def n_points(self) -> int:
        """Blocks (time points) per window."""
        return int(round(self.window_s * self.feature_rate_hz))

    @property
    def stride_blocks(self) -> int:
        return int(round(self.stride_s * self.feature_rate_hz))

    @property
    def window_samples(self) -> int:
        """Stream samples covered by one window."""
        return self.n_points * self.decimation

    @property
    def channels(self) -> tuple[str, ...]:
        """Channel names in column order (templated channels named ``dev_<raw name>``)."""
        tpl = set(self.template_channels)
        return tuple(f"dev_{c}" if c in tpl else c for c in self.raw_channels)

    @property
    def template_channels(self) -> tuple[str, ...]:
        """Raw names of the channels replaced by their template deviation, in column order
        (empty for ``template="none"``, and for an encoder-only layout with "torque")."""
        if self.template == "none":
            return ()
        keep = ("tau_",) if self.template == "torque" else ("tau_", "q_")
        return tuple(c for c in self.raw_channels if c.startswith(keep))

    @property
    def raw_channels(self) -> tuple[str, ...]:
        """Channel names of the raw signals in column order (before any template)."""
        tau = ()
        if self.torque in ("spring", "spring+dob"):
            tau += tuple(f"tau_spring_{j}" for j in self.joints)
        if self.torque in ("dob", "spring+dob"):
            tau += tuple(f"tau_hat_{j}" for j in self.joints)
        enc = tuple(f"q_{j}" for j in self.joints) + ("phase_sin", "phase_cos")
        return {"both": tau + enc, "torque": tau, "encoder": enc}[self.inputs]

    @property
    def modalities(self) -> tuple[str, ...]:
        """The measured modalities this layout's features depend on, of ``("torque",
        "encoder")``: the interaction torque, and the joint kinematics (the angle channels,
        and the encoder-driven gait phase, which the phase channels carry and by which a
        phase template indexes its bins). So a ``"torque"`` layout *with* a template uses
        both: its torque deviations are taken against the template at the encoder phase."""
        out = []
        if self.inputs != "encoder":
            out.append("torque")
        if self.inputs != "torque" or self.template_channels:
            out.append("encoder")
        return tuple(out)

    @property
    def uses_dob(self) -> bool:
        """True when the torque channels need the disturbance-observer estimate tau_hat."""
        return self.inputs != "encoder" and self.torque != "spring"

    @property
    def uses_spring(self) -> bool:
        return self.inputs != "encoder" and self.torque != "dob"

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @property
    def n_inputs(self) -> int:
        """Length of a flattened window (network input size)."""
        return self.n_points * self.n_channels

    def raw_layout(self) -> WindowSpec:
        """The same layout without a template (the raw signals)."""
        d = asdict(self)
        d["template"] = "none"
        return WindowSpec(**d)

    def with_inputs(self, inputs: str) -> WindowSpec:
        """The same geometry with another input selection."""
        d = asdict(self)
        d["inputs"] = inputs
        return WindowSpec(**d)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["joints"] = list(self.joints)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> WindowSpec:
        d = dict(d)
        d["joints"] = tuple(d["joints"])
        d.setdefault("torque", "spring")          # model files without these fields
        d.setdefault("template", "none")
        d.setdefault("template_bins", 50)
        return cls(**d)


def phase_bins(phase, n_bins: int) -> np.ndarray:
    """Template bin of each phase sample, (n,) int in [0, n_bins]; ``n_bins`` (one past the
    last bin) marks a non-finite phase. Bin k covers phases [2 pi k / n_bins, 2 pi (k+1) /
    n_bins) of any branch; the streaming scorer computes the same bin with the same float
    operations."""
    ph = np.asarray(phase, dtype=np.float64).reshape(-1)
    ok = np.isfinite(ph)
    b = np.full(ph.shape, n_bins, dtype=np.intp)
    b[ok] = (np.mod(ph[ok], _TWO_PI) / _TWO_PI * n_bins).astype(np.intp) % n_bins
    return b


def _phase_bin(phase: float, n_bins: int) -> int:
    """:func:`phase_bins` of one sample (hot path)."""
    if not -math.inf < phase < math.inf:
        return n_bins
    return int((phase % _TWO_PI) / _TWO_PI * n_bins) % n_bins


@dataclass(frozen=True, eq=False)
class PhaseTemplate:
    """A wearer's normal signals per gait-phase bin: mean ``T`` and standard deviation ``S``.

    eq. phase_template (exohil, not in the paper):

    .. math:: d_c(t) = \\frac{x_c(t) - T_c(b(t))}{S_c(b(t))}, \\qquad
              b(t) = \\lfloor n_{bins} \\, (\\phi(t) \\bmod 2\\pi) / 2\\pi \\rfloor

    with ``T_c(b)`` and ``S_c(b)`` the mean and standard deviation of channel ``c`` over the
    normal-walking samples whose phase falls in bin ``b`` (``S`` floored at
    :data:`TEMPLATE_STD_FLOOR_NM` / :data:`TEMPLATE_STD_FLOOR_RAD`), and ``phi`` the
    encoder-driven oscillator phase of the stream (what the robot observes, never the
    wearer's intended phase). A departure from the paper's raw windows: the paper feeds the
    VAE the raw torque and angle; a torque window of an assisted wearer is then dominated by
    the wearer's own gait (how far it is from the robot's reference), and conflicts that
    change the torque only at some phases (a hold, a stumble, a tremor) hide in it. Measured
    by ``exohil anomaly benchmark`` (docs/results/anomaly.md). The same idea as the Fig. 12
    stand-in score (:class:`exohil.studies.control.simulated.TemplateScore`), here as input
    channels of the detector.

    Attributes
    ----------
    channels : tuple of str
        Raw channel names (``spec.raw_channels`` entries), column order of the arrays.
    mean, std : array (n_bins, n_channels)
        ``T`` and ``S`` (``std`` already floored, > 0).
    kind : str
        ``"wearer"`` (learned on one wearer's normal walking) or ``"population"`` (pooled
        over the training wearers: the fallback a model file carries).
    n_samples : int
        Finite samples it was learned from.
    """

    channels: tuple
    mean: np.ndarray
    std: np.ndarray
    kind: str = "wearer"
    n_samples: int = 0

    def __post_init__(self):
        m = np.array(self.mean, dtype=np.float64, ndmin=2)
        sd = np.array(self.std, dtype=np.float64, ndmin=2)
        ch = tuple(str(c) for c in self.channels)
        if m.shape != sd.shape or m.ndim != 2 or m.shape[1] != len(ch) or m.shape[0] < 1:
            raise ParameterError(f"PhaseTemplate: mean {m.shape} and std {sd.shape} must both "
                                 f"be (n_bins, {len(ch)} channels)")
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(sd)) and np.all(sd > 0)):
            raise ParameterError("PhaseTemplate: mean must be finite and std finite and > 0")
        m.setflags(write=False)
        sd.setflags(write=False)
        object.__setattr__(self, "channels", ch)
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "std", sd)
        object.__setattr__(self, "kind", str(self.kind))
        object.__setattr__(self, "n_samples", int(self.n_samples))

    @property
    def n_bins(self) -> int:
        return int(self.mean.shape[0])

    def subset(self, channels) -> PhaseTemplate:
        """The template of some of its channels (in the given order); ModelMismatchError if
        one is missing."""
        channels = tuple(channels)
        missing = [c for c in channels if c not in self.channels]
        if missing:
            raise ModelMismatchError(f"the phase template has channels {self.channels}, not "
                                     f"{missing}")
        idx = [self.channels.index(c) for c in channels]
        return PhaseTemplate(channels, self.mean[:, idx], self.std[:, idx], self.kind,
                             self.n_samples)

    def deviation(self, values, phase) -> np.ndarray:
        """eq. phase_template: ``(values - T(bin)) / S(bin)``, (n, n_channels); NaN where the
        phase is not finite. ``values`` (n, n_channels) in :attr:`channels` order, ``phase``
        (n,) rad."""
        x = np.asarray(values, dtype=np.float64)
        b = phase_bins(phase, self.n_bins)
        if x.ndim != 2 or x.shape != (b.size, len(self.channels)):
            raise ParameterError(f"PhaseTemplate.deviation: values {x.shape} must be "
                                 f"(n_steps={b.size}, {len(self.channels)})")
        mean, inv = self._extended()
        return (x - mean[b]) * inv[b]

    def _extended(self):
        """(mean, 1 / std) with one extra row of NaN for the bin of a non-finite phase."""
        nan = np.full((1, len(self.channels)), np.nan)
        return (np.concatenate([self.mean, nan]), np.concatenate([1.0 / self.std, nan]))


def _std_floor(name: str) -> float:
    return TEMPLATE_STD_FLOOR_RAD if name.startswith("q_") else TEMPLATE_STD_FLOOR_NM


def fit_template(tau_spring, q, phase, spec: WindowSpec, tau_hat=None, *,
                 kind: str = "wearer") -> PhaseTemplate:
    """Learn the :class:`PhaseTemplate` of ``spec.template_channels`` from normal walking.

    Arguments as :func:`build_features` (one wearer's stream, or several concatenated for a
    ``"population"`` template). Samples with a non-finite value or phase are skipped; a bin
    with fewer than 2 samples gets the channel's mean and standard deviation over all
    samples. Needs at least ``2 * spec.template_bins`` finite samples (ParameterError).
    """
    if spec.template == "none":
        raise ParameterError("fit_template: the layout has no template (template='none')")
    raw = spec.raw_layout()
    F = build_features(tau_spring, q, phase, raw, tau_hat=tau_hat)
    names = spec.template_channels
    x = F[:, [raw.channels.index(c) for c in names]]
    nb = spec.template_bins
    b = phase_bins(phase, nb)
    ok = (b < nb) & np.all(np.isfinite(x), axis=1)
    x, b = x[ok], b[ok]
    if x.shape[0] < 2 * nb:
        raise ParameterError(f"fit_template needs at least {2 * nb} finite samples of normal "
                             f"walking, got {x.shape[0]}. Fix: record a few more seconds")
    cnt = np.bincount(b, minlength=nb).astype(np.float64)
    k = x.shape[1]
    sums = np.zeros((nb, k))
    sq = np.zeros((nb, k))
    np.add.at(sums, b, x)
    mean_all = x.mean(axis=0)
    np.add.at(sq, b, (x - mean_all) ** 2)
    few = cnt < 2
    c = np.where(few, 1.0, cnt)[:, None]
    mean = sums / c
    # variance about the bin mean from moments about the global mean (numerically safe)
    var = np.maximum(sq / c - (mean - mean_all) ** 2, 0.0)
    mean[few] = mean_all
    var[few] = x.var(axis=0)
    floor = np.array([_std_floor(n) for n in names])
    std = np.maximum(np.sqrt(var), floor)
    return PhaseTemplate(names, mean, std, kind, int(x.shape[0]))


def build_features(tau_spring, q, phase, spec: WindowSpec, tau_hat=None,
                   template: PhaseTemplate | None = None) -> np.ndarray:
    """Per-sample feature matrix in the column order of ``spec.channels``.

    Parameters
    ----------
    tau_spring : array (n_steps, len(spec.joints))
        Spring deflection torque K (theta - q), N*m (may be None when the layout has no
        spring channel: ``spec.torque == "dob"`` or ``inputs == "encoder"``).
    q : array (n_steps, len(spec.joints))
        Joint angles, rad.
    phase : array (n_steps,)
        Gait phase, rad (any branch: only sin and cos enter).
    tau_hat : array (n_steps, len(spec.joints)) or None
        Disturbance-observer estimate of the interaction torque, N*m; required when
        ``spec.torque`` is "dob" or "spring+dob".
    template : PhaseTemplate or None
        The wearer's template; required when ``spec.template_channels`` is not empty (its
        channels must include them, and it must have ``spec.template_bins`` bins). The
        templated columns hold eq. phase_template (NaN where the phase is not finite).

    Returns
    -------
    array (n_steps, spec.n_channels)
    """
    if spec.template_channels:
        if template is None:
            raise ParameterError(
                f"the layout uses phase-template deviation channels (template="
                f"{spec.template!r}) but no template was given. Fix: learn one with "
                "fit_template on normal walking of the wearer (or "
                "detector.calibrate_wearer_stream)")
        if template.n_bins != spec.template_bins:
            raise ModelMismatchError(f"the phase template has {template.n_bins} bins, the "
                                     f"layout {spec.template_bins}")
        raw = spec.raw_layout()
        F = build_features(tau_spring, q, phase, raw, tau_hat=tau_hat)
        names = spec.template_channels
        cols = [raw.channels.index(c) for c in names]
        F[:, cols] = template.subset(names).deviation(F[:, cols], phase)
        return F
    nj = len(spec.joints)
    qq = np.asarray(q, dtype=np.float64)
    ph = np.asarray(phase, dtype=np.float64).reshape(-1)
    n = ph.size
    if tau_spring is None and not spec.uses_spring:
        tau = np.zeros((n, nj))                      # not part of this layout
    else:
        tau = np.asarray(tau_spring, dtype=np.float64)
        tau = tau.reshape(-1, 1) if tau.ndim == 1 else tau
    qq = qq.reshape(-1, 1) if qq.ndim == 1 else qq
    if tau.shape != (n, nj) or qq.shape != (n, nj):
        raise ParameterError(f"build_features: tau_spring {tau.shape} and q {qq.shape} must be "
                             f"(n_steps={n}, n_joints={nj}) like phase and spec.joints")
    cols = []
    if spec.uses_dob:
        if tau_hat is None:
            raise ParameterError(f"the layout uses the disturbance-observer torque "
                                 f"(torque={spec.torque!r}) but no tau_hat was given. Fix: pass "
                                 "tau_hat (the log of an impedance mode) or use torque='spring'")
        th = np.asarray(tau_hat, dtype=np.float64)
        th = th.reshape(-1, 1) if th.ndim == 1 else th
        if th.shape != (n, nj):
            raise ParameterError(f"build_features: tau_hat {th.shape} must be (n_steps={n}, "
                                 f"n_joints={nj})")
    if spec.uses_spring:
        cols.append(tau)
    if spec.uses_dob:
        cols.append(th)
    if spec.inputs in ("both", "encoder"):
        with np.errstate(invalid="ignore"):          # sin(inf) = NaN marks the window
            cols += [qq, np.sin(ph)[:, None], np.cos(ph)[:, None]]
    return np.concatenate(cols, axis=1)


def _n_windows(n_steps: int, spec: WindowSpec) -> int:
    n_blocks = n_steps // spec.decimation
    if n_blocks < spec.n_points:
        return 0
    return (n_blocks - spec.n_points) // spec.stride_blocks + 1


def window_end_index(n_steps: int, spec: WindowSpec) -> np.ndarray:
    """Index of the last stream sample of each window, shape (n_windows,) int."""
    k = np.arange(_n_windows(n_steps, spec))
    return (k * spec.stride_blocks + spec.n_points) * spec.decimation - 1


def make_windows(features, spec: WindowSpec) -> np.ndarray:
    """Cut a feature stream into block-averaged windows.

    Window ``k`` covers stream samples ``[k * stride, k * stride + window)`` (in samples), is
    averaged over blocks of ``spec.decimation`` samples and has shape (n_points, n_channels).
    A block with a NaN sample is NaN. A stream shorter than one window gives zero windows.

    Parameters
    ----------
    features : array (n_steps, spec.n_channels)

    Returns
    -------
    array (n_windows, spec.n_points, spec.n_channels)
    """
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != spec.n_channels:
        raise ModelMismatchError(f"features of shape {f.shape} do not match the layout "
                                 f"{spec.channels} ({spec.n_channels} channels)")
    nw = _n_windows(f.shape[0], spec)
    if nw == 0:
        return np.empty((0, spec.n_points, spec.n_channels))
    d = spec.decimation
    n_blocks = f.shape[0] // d
    blocks = f[:n_blocks * d].reshape(n_blocks, d, f.shape[1]).mean(axis=1)
    view = np.lib.stride_tricks.sliding_window_view(blocks, spec.n_points, axis=0)
    view = view[::spec.stride_blocks][:nw]          # (n_windows, n_channels, n_points)
    return np.ascontiguousarray(view.transpose(0, 2, 1))


def window_labels(labels, spec: WindowSpec, min_fraction: float = 0.5) -> np.ndarray:
    """Window labels from per-sample labels (e.g. True in a conflict), shape (n_windows,) bool.

    A window is positive when at least ``min_fraction`` of its samples are labelled, or when it
    holds a whole labelled episode too short to fill that fraction (a 0.3 s stumble in a 1 s
    window), so that short conflicts are not lost.
    """
    lab = np.asarray(labels).astype(bool).reshape(-1)
    ends = window_end_index(lab.size, spec)
    if ends.size == 0:
        return np.zeros(0, dtype=bool)
    n_win = spec.window_samples
    starts = ends - n_win + 1
    c = np.concatenate([[0], np.cumsum(lab)])
    count = c[ends + 1] - c[starts]
    out = count >= min_fraction * n_win
    edges = np.diff(np.concatenate([[0], lab.astype(np.int8), [0]]))
    run_start = np.flatnonzero(edges == 1)
    run_end = np.flatnonzero(edges == -1)            # exclusive
    for r0, r1 in zip(run_start, run_end, strict=True):
        if r1 - r0 < min_fraction * n_win:
            out |= (starts <= r0) & (ends >= r1 - 1)
    return out


# --------------------------------------------------------------------------------------------
# Detectors
# --------------------------------------------------------------------------------------------
def _check_windows(X, spec: WindowSpec, what: str) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 2 and X.shape[1] == spec.n_inputs:
        X = X.reshape(-1, spec.n_points, spec.n_channels)
    if X.ndim != 3 or X.shape[1:] != (spec.n_points, spec.n_channels):
        raise ModelMismatchError(
            f"{what}: windows of shape {X.shape[1:] if X.ndim == 3 else X.shape} do not match "
            f"the model's layout (n_points={spec.n_points}, channels={spec.channels})",
        )
    return X


class _WindowDetector:
    """Shared machinery: min-max normalisation, NaN handling, score quantiles."""

    spec: WindowSpec

    def _normalise(self, X: np.ndarray) -> np.ndarray:
        """(n, n_points, n_channels) -> flattened, min-max normalised (n, n_inputs)."""
        Xn = (X - self.data_min_) * self._inv_range_
        return Xn.reshape(X.shape[0], -1)

    def _prepare_fit(self, X):
        X = _check_windows(X, self.spec, f"{type(self).__name__}.fit")
        ok = np.all(np.isfinite(X), axis=(1, 2))
        X = X[ok]
        if X.shape[0] < 2:
            raise ParameterError(f"{type(self).__name__}.fit needs at least 2 finite windows, "
                                 f"got {X.shape[0]}")
        self.data_min_ = X.min(axis=(0, 1))
        self.data_max_ = X.max(axis=(0, 1))
        rng_ = self.data_max_ - self.data_min_
        # A constant channel would divide by zero: leave it un-scaled (range 1).
        self._inv_range_ = 1.0 / np.where(rng_ > 1e-12, rng_, 1.0)
        self.n_features_in_ = self.spec.n_inputs
        self.score_scale_ = 1.0
        if not hasattr(self, "template_"):
            self.template_ = None
        return X

    # --- phase template (layouts with template != "none") -----------------------------
    def set_template(self, template: PhaseTemplate | None) -> _WindowDetector:
        """Use ``template`` (a :class:`PhaseTemplate` covering ``spec.template_channels``
        with ``spec.template_bins`` bins; it is cut to those channels) for later features
        and streaming scorers; None removes it. Returns self."""
        if template is None or not self.spec.template_channels:
            self.template_ = None                  # (nothing to template in this layout)
            return self
        if not isinstance(template, PhaseTemplate):
            raise ParameterError(f"set_template expects a PhaseTemplate, got "
                                 f"{type(template).__name__}")
        if template.n_bins != self.spec.template_bins:
            raise ModelMismatchError(f"the phase template has {template.n_bins} bins, the "
                                     f"model's layout {self.spec.template_bins}")
        self.template_ = template.subset(self.spec.template_channels)
        return self

    def fit_wearer_template(self, tau_spring, q, phase, tau_hat=None) -> _WindowDetector:
        """Learn this wearer's :class:`PhaseTemplate` from a stream of normal walking
        (arguments as :func:`build_features`) and use it; returns self. No-op for a layout
        without template channels."""
        if self.spec.template_channels:
            self.template_ = fit_template(tau_spring, q, phase, self.spec, tau_hat=tau_hat)
        return self

    def features(self, tau_spring, q, phase, tau_hat=None) -> np.ndarray:
        """:func:`build_features` in this model's layout with its template, (n_steps,
        n_channels)."""
        return build_features(tau_spring, q, phase, self.spec, tau_hat=tau_hat,
                              template=getattr(self, "template_", None))

    def calibrate_wearer_stream(self, tau_spring, q, phase, tau_hat=None,
                                min_windows: int = MIN_CALIBRATION_WINDOWS
                                ) -> _WindowDetector:
        """Per-wearer calibration from a stream of the new wearer's normal walking: learn
        the wearer's phase template (layouts with one, :meth:`fit_wearer_template`), then
        :meth:`calibrate_wearer` on the windows of the same stream. Returns self.

        The template is learned on the very samples whose median score sets the scale, so
        that median is of in-sample windows (the benchmark does the same, and trains on
        windows with in-sample templates)."""
        self._check_fitted()
        self.fit_wearer_template(tau_spring, q, phase, tau_hat)
        X = make_windows(self.features(tau_spring, q, phase, tau_hat), self.spec)
        return self.calibrate_wearer(X, min_windows=min_windows)

    def _split(self, n: int, fraction: float, seed: int):
        idx = np.random.default_rng(seed).permutation(n)
        n_val = int(round(fraction * n))
        if n_val < 1 or n - n_val < 2:
            return idx, idx
        return idx[n_val:], idx[:n_val]

    def _set_quantiles(self, scores: np.ndarray) -> None:
        s = scores[np.isfinite(scores)]
        self.normal_scores_ = np.sort(s)
        self.normal_score_quantiles_ = {float(p): float(np.quantile(s, p))
                                        for p in QUANTILE_LEVELS}
        self.threshold_ = self.normal_score_quantiles_[0.99]

    def _check_fitted(self):
        if not hasattr(self, "data_min_"):
            raise ParameterError(f"{type(self).__name__} is not fitted: call fit(X) first")

    def score_windows(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Anomaly scores and validity of windows.

        Parameters
        ----------
        X : array (n, n_points, n_channels) or (n, n_inputs), raw (un-normalised) windows

        Returns
        -------
        scores : array (n,), NaN where invalid; higher = more anomalous
        valid : array (n,) bool, False for windows with NaN/inf
        """
        self._check_fitted()
        X = _check_windows(X, self.spec, f"{type(self).__name__}.score_samples")
        valid = np.all(np.isfinite(X), axis=(1, 2))
        scores = np.full(X.shape[0], np.nan)
        if np.any(valid):
            scores[valid] = self._score_impl(self._normalise(X[valid])) * self.score_scale_
        return scores, valid

    def score_samples(self, X) -> np.ndarray:
        """Anomaly score per window (n,), NaN for invalid windows (see :meth:`score_windows`)."""
        return self.score_windows(X)[0]

    def calibrate(self, X) -> _WindowDetector:
        """Recompute :attr:`normal_score_quantiles_` from other normal windows; returns self."""
        s = self.score_samples(X)
        if not np.any(np.isfinite(s)):
            raise ParameterError("calibrate needs at least one finite window")
        self._set_quantiles(s)
        return self

    def calibrate_wearer(self, X, min_windows: int = MIN_CALIBRATION_WINDOWS
                         ) -> _WindowDetector:
        """Per-wearer calibration on normal windows ``X`` of one wearer; returns self.

        Sets :attr:`score_scale_` to 1 / (median raw score of ``X``), so every later score
        (:meth:`score_windows`, and a :class:`StreamingScorer` made afterwards) is the raw
        score divided by this wearer's normal median (1 = typical for this wearer), and
        recomputes :attr:`normal_score_quantiles_`, :attr:`normal_scores_` and
        :attr:`threshold_` from the calibrated scores of ``X``. Calling it again replaces the
        previous calibration (it is always relative to the raw score).

        A departure from the paper (which reports per-participant traces, Figs. 7-8, but no
        calibration step): the normal interaction torque of an assisted wearer depends on how
        far their gait is from the robot's reference, so raw scores of different wearers are
        on different scales. ``X``: (n, n_points, n_channels) windows of normal walking,
        e.g. the first 15 s with the robot assisting; at least ``min_windows`` finite ones
        (10 = 2 s of walking at the default 1 s / 0.1 s windows).
        """
        self._check_fitted()
        self.score_scale_ = 1.0
        s = self.score_samples(X)
        s = s[np.isfinite(s)]
        if s.size < min_windows:
            raise ParameterError(f"calibrate_wearer needs at least {min_windows} finite "
                                 f"windows of normal walking, got {s.size}. Fix: record "
                                 "a few more seconds")
        med = float(np.median(s))
        if not med > 0:
            raise ParameterError(f"calibrate_wearer: the median normal score is {med}; "
                                 "cannot scale by it")
        self.score_scale_ = 1.0 / med
        self._set_quantiles(s * self.score_scale_)
        return self


class VAEDetector(_WindowDetector):
    """The paper's conflict detector: a VAE on windows, score s = reconstruction MSE.

    Parameters
    ----------
    spec : WindowSpec
        Feature layout and windows (``spec.inputs`` selects both / torque / encoder).
    hidden, latent : int
        Hidden layer width and latent dimension of the MLP encoder/decoder.
    epochs, batch_size, lr, beta :
        Adam training; ``beta`` weights the KL term. eq. (L_VAE) has weight 1; the default 0.1
        is a departure: on min-max normalised windows, weight 1 equals a Gaussian decoder of
        variance 0.5, far above the data's noise, and over-smooths the reconstruction (on the
        simulator it lowers the held-out AUC, see docs/decisions/index.md).
    seed : int
        Seeds torch (initialisation, batches, eps) and the validation split.
    validation_fraction : float
        Fraction of the training windows held out (seeded) and used only to compute
        :attr:`normal_score_quantiles_`, so the quantiles describe unseen normal windows.
    threads : int or None
        torch threads during training (restored after); None leaves torch's setting.
    channel_weighting : {"none", "residual"}
        ``"none"`` (default): s is the plain mean squared error, eq. (s). ``"residual"``: each
        channel's squared error is divided by that channel's mean squared error on the
        held-out normal windows (times their mean, so the scale of s is kept), i.e. a
        Gaussian decoder with a per-channel variance; a departure that stops channels with a
        large irreducible error (quantised spring torque, the phase) from drowning the
        others. Stored in the model file; the streaming scorer applies it too.
    score_pool_s : float or None
        None (default): s is the mean squared error over the whole window, eq. (s).
        A duration (s, a whole number of ``1 / spec.feature_rate_hz`` blocks, at most the
        window): s is the *largest* mean squared error over the runs of that many seconds
        inside the window (every start, one block apart). A departure from eq. (s) for
        conflicts shorter than the window: a 0.3 s stumble fills a third of a 1 s window,
        and the window mean dilutes its error by three (chosen on validation, see
        docs/decisions/index.md). Stored in the model file; the streaming scorer applies it
        too.

    Fitted attributes
    -----------------
    weights_ : dict of arrays, ``data_min_``, ``data_max_`` (n_channels,), ``loss_history_``,
    ``channel_mse_`` (n_channels,) mean squared error per channel on the held-out normal
    windows, ``channel_weights_`` (n_channels,) (ones unless ``channel_weighting="residual"``),
    ``normal_score_quantiles_`` ({level: score}, levels :data:`QUANTILE_LEVELS`), ``threshold_``
    (the 0.99 quantile), ``normal_scores_`` (the sorted scores of the held-out normal windows,
    e.g. for :func:`exohil.control.calibrate_score_scaling`), ``n_features_in_``,
    ``score_scale_`` (1.0, or 1 / the wearer's normal median after :meth:`calibrate_wearer`;
    :meth:`channel_errors` is *not* scaled).
    """

    def __init__(self, spec: WindowSpec | None = None, *, hidden: int = 128, latent: int = 16,
                 epochs: int = 60, batch_size: int = 128, lr: float = 2e-3, beta: float = 0.1,
                 seed: int = 0, validation_fraction: float = 0.1, threads: int | None = 1,
                 channel_weighting: str = "none", score_pool_s: float | None = None):
        self.spec = spec if spec is not None else WindowSpec()
        self.hidden = hidden
        self.latent = latent
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.beta = beta
        self.seed = seed
        self.validation_fraction = validation_fraction
        self.threads = threads
        self.channel_weighting = channel_weighting
        self.score_pool_s = score_pool_s
        self._pool_points()                       # a bad duration fails here, not after fit

    def _pool_points(self) -> tuple[int, int] | None:
        """``(n_points, k)`` of :attr:`score_pool_s` for :class:`NumpyVAE`, or None."""
        d = self.score_pool_s
        if d is None:
            return None
        P = self.spec.n_points
        ok = isinstance(d, (int, float)) and not isinstance(d, bool)
        k = d * self.spec.feature_rate_hz if ok else math.nan
        if not (math.isfinite(k) and abs(k - round(k)) < 1e-6 and 1 <= round(k) <= P):
            raise ParameterError(
                f"VAEDetector.score_pool_s must be None or a whole number of "
                f"{1 / self.spec.feature_rate_hz:g} s blocks between one block and the window "
                f"({self.spec.window_s:g} s), got {d!r}")
        return P, int(round(k))

    def _check_params(self):
        if self.channel_weighting not in CHANNEL_WEIGHTINGS:
            raise ParameterError(f"VAEDetector.channel_weighting must be one of "
                                 f"{CHANNEL_WEIGHTINGS}, got {self.channel_weighting!r}")
        for name in ("hidden", "latent", "epochs", "batch_size"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ParameterError(f"VAEDetector.{name} must be an integer >= 1, got {v!r}")
        if not (self.lr > 0 and self.beta >= 0 and 0 <= self.validation_fraction < 1):
            raise ParameterError("VAEDetector needs lr > 0, beta >= 0 and "
                                 "0 <= validation_fraction < 1")

    def fit(self, X, y=None, progress=None) -> VAEDetector:
        """Train on normal windows ``X`` (n, n_points, n_channels); NaN windows are skipped.

        ``progress``, if given, is called with 1 after each epoch.
        """
        self._check_params()
        X = self._prepare_fit(X)
        Xn = self._normalise(X)
        tr, val = self._split(Xn.shape[0], self.validation_fraction, self.seed)
        self.weights_, self.loss_history_ = train_vae(
            Xn[tr], hidden=int(self.hidden), latent=int(self.latent), epochs=int(self.epochs),
            batch_size=int(self.batch_size), lr=float(self.lr), beta=float(self.beta),
            seed=int(self.seed), threads=self.threads, progress=progress)
        plain = NumpyVAE(self.weights_)
        P, C = self.spec.n_points, self.spec.n_channels
        e = plain.squared_errors(Xn[val]).reshape(-1, P, C)
        self.channel_mse_ = e.mean(axis=(0, 1))
        self._set_weights(self.channel_weights_for(self.channel_weighting))
        self._set_quantiles(self._np.score_batch(Xn[val]))
        return self

    def channel_weights_for(self, weighting: str) -> np.ndarray:
        """Channel weights (n_channels,) of a weighting (see ``channel_weighting``)."""
        if weighting == "none":
            return np.ones(self.spec.n_channels)
        m = np.maximum(self.channel_mse_, 1e-12)
        return float(np.mean(m)) / m

    def _set_weights(self, weights: np.ndarray) -> None:
        self.channel_weights_ = np.asarray(weights, dtype=np.float64)
        scale = (None if np.all(self.channel_weights_ == 1.0)
                 else np.tile(np.sqrt(self.channel_weights_), self.spec.n_points))
        self._np = NumpyVAE(self.weights_, scale, self._pool_points())

    def channel_errors(self, X) -> np.ndarray:
        """Unweighted mean squared reconstruction error per channel, (n, n_channels); NaN rows
        for invalid windows. ``(channel_errors(X) * w).mean(1)`` is the score with weights w
        when :attr:`score_pool_s` is None (the errors are always whole-window means).
        """
        self._check_fitted()
        X = _check_windows(X, self.spec, "VAEDetector.channel_errors")
        valid = np.all(np.isfinite(X), axis=(1, 2))
        out = np.full((X.shape[0], self.spec.n_channels), np.nan)
        if np.any(valid):
            e = self._np.squared_errors(self._normalise(X[valid]))
            out[valid] = e.reshape(-1, self.spec.n_points, self.spec.n_channels).mean(axis=1)
        return out

    def _score_impl(self, Xn: np.ndarray) -> np.ndarray:
        return self._np.score_batch(Xn)

    def torch_module(self):
        """The trained network as a torch module (float32), e.g. for timing or export."""
        self._check_fitted()
        return net_from_weights(self.weights_)

    def streaming_scorer(self, dt: float, joints=None, inputs: str | None = None
                         ) -> StreamingScorer:
        """A :class:`StreamingScorer` for a stream of period ``dt`` (s)."""
        return StreamingScorer(self, dt, joints=joints, inputs=inputs)

    # --- model files -----------------------------------------------------------------
    def check_matches(self, spec: WindowSpec) -> None:
        """Raise :class:`ModelMismatchError` unless ``spec`` is this model's layout."""
        mine = self.spec
        diffs = [f"{k}: model {getattr(mine, k)!r} vs stream {getattr(spec, k)!r}"
                 for k in ("inputs", "torque", "template", "template_bins", "joints",
                           "window_s", "stride_s", "sample_rate_hz", "feature_rate_hz")
                 if getattr(mine, k) != getattr(spec, k)
                 and not (k == "template_bins" and mine.template == "none")]
        if diffs:
            raise ModelMismatchError("the anomaly model was trained on other features: "
                                     + "; ".join(diffs),
                                     )

    def save(self, path) -> None:
        """Write the model to ``path`` (.npz of plain arrays + a JSON header), atomically.

        Contents: ``meta`` (JSON: format, format_version, spec incl. channel names,
        hyper-parameters, quantiles, the template's channels and kind), ``data_min``,
        ``data_max``, the weights, and ``template_mean`` / ``template_std`` (n_bins,
        n_template_channels) when the model has a phase template.
        """
        self._check_fitted()
        meta = {
            "format": MODEL_FORMAT, "format_version": MODEL_FORMAT_VERSION,
            "spec": self.spec.to_dict(), "channels": list(self.spec.channels),
            "n_inputs": self.spec.n_inputs,
            "params": {k: getattr(self, k) for k in _SAVED_PARAMS},
            "normal_score_quantiles": {repr(k): v
                                       for k, v in self.normal_score_quantiles_.items()},
            "loss_history": [float(v) for v in self.loss_history_],
            "normalisation": "min-max per channel over the training windows",
            "score_scale": float(self.score_scale_),
        }
        arrays = {"meta": np.array(json.dumps(meta, sort_keys=True)),
                  "data_min": self.data_min_, "data_max": self.data_max_,
                  "normal_scores": self.normal_scores_, "channel_mse": self.channel_mse_,
                  "channel_weights": self.channel_weights_}
        tpl = getattr(self, "template_", None)
        if tpl is not None:
            meta["template"] = {"channels": list(tpl.channels), "kind": tpl.kind,
                                "n_samples": tpl.n_samples}
            arrays["meta"] = np.array(json.dumps(meta, sort_keys=True))
            arrays["template_mean"] = np.asarray(tpl.mean)
            arrays["template_std"] = np.asarray(tpl.std)
        arrays.update({k: self.weights_[k] for k in WEIGHT_NAMES})
        with atomic_path(path, ".npz.part") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path, expect: WindowSpec | None = None) -> VAEDetector:
        """Read a model written by :meth:`save` (no pickle: ``allow_pickle=False``).

        ``expect``: the layout of the stream the model will score; a model trained on other
        features raises :class:`ModelMismatchError`.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such anomaly model file")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise FormatError(f"not a readable anomaly model ({exc})", path=path,
                              fix="re-create it with `exohil anomaly train`") from exc
        if "meta" not in arrays:
            raise FormatError("not an exohil anomaly model (no meta)", path=path)
        try:
            meta = json.loads(str(arrays["meta"]))
        except json.JSONDecodeError as exc:
            raise FormatError(f"corrupt model header ({exc})", path=path) from exc
        if meta.get("format") != MODEL_FORMAT:
            raise FormatError(f"not an exohil anomaly model (format={meta.get('format')!r})",
                              path=path)
        if meta.get("format_version") not in _READABLE_FORMAT_VERSIONS:
            raise FormatError(f"anomaly model format version {meta.get('format_version')}, "
                              f"this exohil reads {list(_READABLE_FORMAT_VERSIONS)}", path=path,
                              fix="re-train the model with this exohil")
        missing = [k for k in ("data_min", "data_max", "channel_mse", "channel_weights",
                               *WEIGHT_NAMES) if k not in arrays]
        if missing:
            raise FormatError(f"anomaly model lacks arrays {missing}", path=path)
        try:
            spec = WindowSpec.from_dict(meta["spec"])
        except (KeyError, TypeError, ParameterError) as exc:
            raise FormatError(f"anomaly model has an invalid window spec ({exc})",
                              path=path) from exc
        if list(spec.channels) != list(meta.get("channels", [])):
            raise ModelMismatchError(f"{path}: stored channel names {meta.get('channels')} do "
                                     f"not match the layout {list(spec.channels)}")
        p = {**_PARAM_DEFAULTS_V1, **meta["params"]} if meta["format_version"] == 1 \
            else meta["params"]
        try:
            det = cls(spec, **{k: p[k] for k in _SAVED_PARAMS})
        except KeyError as exc:
            raise FormatError(f"anomaly model lacks parameter {exc}", path=path) from None
        except ParameterError as exc:
            raise FormatError(f"anomaly model has invalid parameters ({exc})",
                              path=path) from exc
        w = {k: np.asarray(arrays[k], dtype=np.float64) for k in WEIGHT_NAMES}
        nc = spec.n_channels
        if (w["enc_w"].shape[0] != spec.n_inputs or w["dec2_w"].shape[1] != spec.n_inputs
                or arrays["data_min"].shape != (nc,) or arrays["data_max"].shape != (nc,)):
            raise ModelMismatchError(f"{path}: weight shapes do not match the layout "
                                     f"({spec.n_inputs} inputs, {nc} channels)")
        det.weights_ = w
        det.data_min_ = np.asarray(arrays["data_min"], dtype=np.float64)
        det.data_max_ = np.asarray(arrays["data_max"], dtype=np.float64)
        r = det.data_max_ - det.data_min_
        det._inv_range_ = 1.0 / np.where(r > 1e-12, r, 1.0)
        det.n_features_in_ = spec.n_inputs
        try:
            det.score_scale_ = float(meta.get("score_scale", 1.0))   # missing field: 1.0
        except (TypeError, ValueError):
            raise FormatError("anomaly model has an invalid score_scale", path=path) from None
        if not (math.isfinite(det.score_scale_) and det.score_scale_ > 0):
            raise FormatError(f"anomaly model has score_scale {det.score_scale_}", path=path)
        det.loss_history_ = list(meta.get("loss_history", []))
        det.normal_score_quantiles_ = {float(k): float(v) for k, v in
                                       meta["normal_score_quantiles"].items()}
        det.threshold_ = det.normal_score_quantiles_[0.99]
        det.normal_scores_ = np.asarray(arrays.get("normal_scores", np.zeros(0)),
                                        dtype=np.float64)
        det.channel_mse_ = np.asarray(arrays["channel_mse"], dtype=np.float64)
        cw = np.asarray(arrays["channel_weights"], dtype=np.float64)
        if det.channel_mse_.shape != (nc,) or cw.shape != (nc,):
            raise ModelMismatchError(f"{path}: channel weights do not match {nc} channels")
        det._set_weights(cw)
        det.template_ = None                       # absent in files without a template
        if "template" in meta:
            t = meta["template"]
            if "template_mean" not in arrays or "template_std" not in arrays:
                raise FormatError("anomaly model names a phase template but lacks its "
                                  "arrays", path=path)
            try:
                tpl = PhaseTemplate(tuple(t["channels"]), arrays["template_mean"],
                                    arrays["template_std"], t.get("kind", "wearer"),
                                    t.get("n_samples", 0))
            except (KeyError, TypeError, ParameterError) as exc:
                raise FormatError(f"anomaly model has an invalid phase template ({exc})",
                                  path=path) from exc
            if tpl.channels != spec.template_channels or tpl.n_bins != spec.template_bins:
                raise ModelMismatchError(f"{path}: the stored phase template "
                                         f"({tpl.channels}, {tpl.n_bins} bins) does not match "
                                         f"the layout ({spec.template_channels}, "
                                         f"{spec.template_bins} bins)")
            det.template_ = tpl
        if expect is not None:
            det.check_matches(expect)
        return det


def load_detector(path, expect: WindowSpec | None = None) -> VAEDetector:
    """Shorthand for :meth:`VAEDetector.load`."""
    return VAEDetector.load(path, expect)


class PCADetector(_WindowDetector):
    """Baseline: PCA reconstruction error (mean squared) on the same normalised windows.

    ``n_components``: int, or a float in (0, 1) = fraction of variance kept.
    """

    def __init__(self, spec: WindowSpec | None = None, *, n_components: int | float = 0.95,
                 seed: int = 0, validation_fraction: float = 0.1):
        self.spec = spec if spec is not None else WindowSpec()
        self.n_components = n_components
        self.seed = seed
        self.validation_fraction = validation_fraction

    def fit(self, X, y=None) -> PCADetector:
        from sklearn.decomposition import PCA
        X = self._prepare_fit(X)
        Xn = self._normalise(X)
        tr, val = self._split(Xn.shape[0], self.validation_fraction, self.seed)
        # covariance_eigh: eigen-decomposition of the (d, d) covariance, much cheaper than a
        # full SVD of the (n, d) windows for n >> d
        self.pca_ = PCA(n_components=self.n_components, svd_solver="covariance_eigh",
                        random_state=self.seed).fit(Xn[tr])
        self._set_quantiles(self._score_impl(Xn[val]))
        return self

    def _score_impl(self, Xn):
        rec = self.pca_.inverse_transform(self.pca_.transform(Xn))
        return np.mean((Xn - rec) ** 2, axis=1)


class IsolationForestDetector(_WindowDetector):
    """Baseline: scikit-learn isolation forest on the same normalised windows.

    Score = ``-IsolationForest.score_samples`` so that higher = more anomalous, as for s.
    """

    def __init__(self, spec: WindowSpec | None = None, *, n_estimators: int = 200,
                 seed: int = 0, validation_fraction: float = 0.1):
        self.spec = spec if spec is not None else WindowSpec()
        self.n_estimators = n_estimators
        self.seed = seed
        self.validation_fraction = validation_fraction

    def fit(self, X, y=None) -> IsolationForestDetector:
        from sklearn.ensemble import IsolationForest
        X = self._prepare_fit(X)
        Xn = self._normalise(X)
        tr, val = self._split(Xn.shape[0], self.validation_fraction, self.seed)
        self.forest_ = IsolationForest(n_estimators=self.n_estimators, random_state=self.seed,
                                       n_jobs=1).fit(Xn[tr])
        self._set_quantiles(self._score_impl(Xn[val]))
        return self

    def _score_impl(self, Xn):
        return -self.forest_.score_samples(Xn)


# --------------------------------------------------------------------------------------------
# Streaming
# --------------------------------------------------------------------------------------------
class StreamingScorer:
    """Scores a VAE detector online, one control sample at a time.

    Push ``(tau_spring, q, phase)`` (and ``tau_hat`` for a model with disturbance-observer
    channels) every control tick with :meth:`push`; every ``stride_s``
    (once a full window has been seen) it scores the latest window and returns True. Before the
    first full window there is no score (``score`` is NaN, ``n_scores`` 0): nothing is
    fabricated. A window that contains a NaN/inf sample gives ``score = NaN`` and
    ``valid = False``. The same windows as :func:`make_windows` are scored.

    The score is multiplied by the detector's ``score_scale_`` as it is when the scorer is
    made (call :meth:`VAEDetector.calibrate_wearer` first for a per-wearer calibrated score).
    A layout with phase-template channels uses the detector's ``template_`` as it is then
    (ParameterError if it has none): every sample's deviation (eq. phase_template) is formed
    before the block average, as :func:`build_features` does.

    All buffers are made here: after construction :meth:`push` allocates no arrays (a doubled
    ring buffer keeps the latest window contiguous), and scoring runs the numpy MLP
    (:class:`exohil.learning.anomaly._vae.NumpyVAE`).

    Parameters
    ----------
    detector : VAEDetector (fitted)
    dt : float
        Stream period (s); must match the model's ``sample_rate_hz`` (relative 1e-6).
    joints : tuple of str, optional
        Joint order of the ``tau_spring`` / ``q`` arrays that will be pushed (default: the
        model's joints). Must contain every joint of the model.
    inputs : str, optional
        If given, the input selection the caller expects; must equal the model's.
    """

    def __init__(self, detector: VAEDetector, dt: float, joints=None,
                 inputs: str | None = None):
        detector._check_fitted()
        spec = detector.spec
        if not (math.isfinite(dt) and dt > 0):
            raise ParameterError(f"dt must be finite and > 0, got {dt}")
        if abs(1.0 / dt - spec.sample_rate_hz) > 1e-6 * spec.sample_rate_hz:
            raise ModelMismatchError(f"the anomaly model expects {spec.sample_rate_hz:g} Hz, the "
                                     f"stream runs at {1.0 / dt:g} Hz")
        if inputs is not None and inputs != spec.inputs:
            raise ModelMismatchError(f"the anomaly model uses inputs {spec.inputs!r}, the stream "
                                     f"expects {inputs!r}")
        stream_joints = tuple(spec.joints if joints is None else joints)
        missing = [j for j in spec.joints if j not in stream_joints]
        if missing:
            raise ModelMismatchError(f"the anomaly model needs joints {missing} that the stream "
                                     f"({stream_joints}) does not provide")
        self.spec = spec
        self.n_stream_joints = len(stream_joints)
        self._idx = np.array([stream_joints.index(j) for j in spec.joints], dtype=np.intp)
        nj = len(spec.joints)
        c = spec.n_channels
        W = spec.n_points
        self._use_tau = spec.uses_spring
        self._use_dob = spec.uses_dob
        self._use_enc = spec.inputs in ("both", "encoder")
        self._acc = np.zeros(c)
        self._x = np.zeros(c)                      # this sample's features
        off = 0
        self._x_tau = self._x[0:nj] if self._use_tau else None
        off = nj if self._use_tau else 0
        self._x_dob = self._x[off:off + nj] if self._use_dob else None
        off += nj if self._use_dob else 0
        self._x_q = self._x[off:off + nj] if self._use_enc else None
        self._i_sin = off + nj
        # phase template (eq. phase_template): per bin, a full-width row of T (0 for the raw
        # channels) and of 1 / S (1 for them), plus a NaN row for a non-finite phase, so the
        # deviation is two ufuncs into self._x (x - 0 and x * 1 leave raw channels exact)
        self._tpl = bool(spec.template_channels)
        if self._tpl:
            tpl = getattr(detector, "template_", None)
            if tpl is None:
                raise ParameterError(
                    f"this anomaly model uses phase-template channels (template="
                    f"{spec.template!r}) but has no template. Fix: "
                    "detector.calibrate_wearer_stream(...) on the wearer's normal walking, or "
                    "a model file saved with one")
            tpl = tpl.subset(spec.template_channels)
            cols = [spec.raw_channels.index(ch) for ch in spec.template_channels]
            nb = tpl.n_bins
            self._n_bins = nb
            tm = np.zeros((nb + 1, c))
            ti = np.ones((nb + 1, c))
            tm[:nb, cols] = tpl.mean
            ti[:nb, cols] = 1.0 / tpl.std
            tm[nb, cols] = math.nan
            ti[nb, cols] = math.nan
            self._tm_rows = [tm[r] for r in range(nb + 1)]
            self._ti_rows = [ti[r] for r in range(nb + 1)]
            self._tm, self._ti = tm, ti             # keep the row views' base alive
        self._tmp = np.zeros(nj)
        self._ring = np.zeros((2 * W, c))
        self._ring_rows = [self._ring[r] for r in range(2 * W)]
        # flat views of the W possible window positions, and the normalisation pre-broadcast to
        # a whole window: broadcasting inside a ufunc would allocate iterator buffers per call
        self._views = [self._ring[s:s + W].reshape(-1) for s in range(W)]
        self._xn = np.zeros(W * c)
        self._dmin = np.tile(detector.data_min_, W)
        self._inv = np.tile(detector._inv_range_, W)
        self._net = NumpyVAE(detector.weights_, detector._np._scale, detector._np.pool)
        self._inv_dec = 1.0 / spec.decimation
        self._scale = float(detector.score_scale_)
        self.reset()

    def reset(self) -> None:
        """Forget the stream (no score until a full window has been pushed again)."""
        self._acc[:] = 0.0
        self._count = 0
        self._n_blocks = 0
        self._bad_until = -1
        self.samples_seen = 0
        self.n_scores = 0
        self.score = math.nan
        self.valid = False

    def push(self, tau_spring: np.ndarray, q: np.ndarray, phase: float,
             tau_hat: np.ndarray | None = None) -> bool:
        """Add one control sample; True if a new score was emitted (then read ``score``).

        ``tau_spring``, ``q`` (and ``tau_hat``, the disturbance-observer estimate, needed only
        by a model with ``spec.torque`` "dob" / "spring+dob") have shape (len(joints),) in the
        stream's joint order (N*m, rad); ``phase`` is the gait phase (rad). Unchecked (hot
        path), except that a dob model pushed without ``tau_hat`` raises ParameterError.
        """
        x = self._x
        if self._use_tau:
            np.take(tau_spring, self._idx, out=self._x_tau)
        if self._use_dob:
            if tau_hat is None:
                raise ParameterError("this anomaly model uses the disturbance-observer torque: "
                                     "push(tau_spring, q, phase, tau_hat)")
            np.take(tau_hat, self._idx, out=self._x_dob)
        if not math.isfinite(phase):           # math.sin(inf) raises; NaN marks the window
            phase = math.nan
        if self._use_enc:
            np.take(q, self._idx, out=self._x_q)
            x[self._i_sin] = math.sin(phase)
            x[self._i_sin + 1] = math.cos(phase)
        if self._tpl:                          # eq. phase_template, in place
            b = _phase_bin(phase, self._n_bins)
            np.subtract(x, self._tm_rows[b], out=x)
            np.multiply(x, self._ti_rows[b], out=x)
        np.add(self._acc, x, out=self._acc)
        self.samples_seen += 1
        self._count += 1
        if self._count < self.spec.decimation:
            return False
        # block complete: write its mean twice into the doubled ring buffer
        W = self.spec.n_points
        b = self._n_blocks
        r = b % W
        row = self._ring_rows[r]
        np.multiply(self._acc, self._inv_dec, out=row)
        self._ring_rows[r + W][:] = row
        self._acc[:] = 0.0
        self._count = 0
        self._n_blocks = b + 1
        if not math.isfinite(float(np.add.reduce(row))):
            self._bad_until = b + W                # the last block index whose window has it
        if self._n_blocks < W or (self._n_blocks - W) % self.spec.stride_blocks:
            return False
        self.n_scores += 1
        if b <= self._bad_until:                   # NaN/inf inside: flag, do not compute
            self.valid = False
            self.score = math.nan
            return True
        window = self._views[(b + 1) % W]
        np.subtract(window, self._dmin, out=self._xn)
        np.multiply(self._xn, self._inv, out=self._xn)
        s = self._net.score(self._xn) * self._scale
        self.valid = math.isfinite(s)
        self.score = s if self.valid else math.nan
        return True
