"""The VAE of the conflict detector: the torch network, its loss, and a numpy evaluator.

The paper's equations live here, once:

- eq. (re-parameterisation), Chen et al. section V, after Kingma & Welling (2013):

  .. math:: \\rho = \\mu + \\sigma \\odot \\epsilon, \\qquad \\epsilon \\sim \\mathcal N(0, I)

- eq. (L_VAE), section V:

  .. math:: \\mathcal L_{VAE}(x^t) = \\lVert x^t - \\hat x^t \\rVert^2
            + KL[\\mathcal N(\\mu, \\sigma), \\mathcal N(0, I)]

  with the closed form of the KL term for a diagonal Gaussian,

  .. math:: KL = \\tfrac12 \\sum_j (\\mu_j^2 + \\sigma_j^2 - 1 - 2 \\log \\sigma_j).

- eq. (s), section V: :math:`s = MSE(x^t, \\hat x^t)`. exohil takes the *mean* over the
  window's elements (the paper writes the squared norm and calls it MSE; the mean makes s
  independent of the window length), and at test time decodes the posterior mean
  :math:`\\rho = \\mu` instead of a random sample, so the score is deterministic.

The numpy evaluator (:class:`NumpyVAE`) runs the trained encoder-mean/decoder path with
preallocated buffers; it is what the streaming scorer uses in the control loop.
"""

from __future__ import annotations

import contextlib
import sys

import numpy as np
import torch
from torch import nn


def kl_std_normal(mu: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
    """KL[N(mu, sigma) || N(0, I)] per sample, summed over the latent dimensions.

    Parameters
    ----------
    mu, log_sigma : tensor, shape (n, d)

    Returns
    -------
    tensor, shape (n,)
    """
    return 0.5 * torch.sum(mu * mu + torch.exp(2.0 * log_sigma) - 1.0 - 2.0 * log_sigma, dim=-1)


def reparameterise(mu: torch.Tensor, log_sigma: torch.Tensor,
                   eps: torch.Tensor) -> torch.Tensor:
    """eq. (re-parameterisation): ``rho = mu + sigma * eps`` (all shapes (n, d))."""
    return mu + torch.exp(log_sigma) * eps


class VAENet(nn.Module):
    """MLP VAE: x (n, d_in) -> hidden -> (mu, log sigma) (n, d_z) -> hidden -> x_hat (n, d_in).

    ReLU hidden layers, linear output (normalised test data may leave [0, 1], so no sigmoid).
    """

    def __init__(self, n_inputs: int, hidden: int, latent: int):
        super().__init__()
        self.enc = nn.Linear(n_inputs, hidden)
        self.mu = nn.Linear(hidden, latent)
        self.log_sigma = nn.Linear(hidden, latent)
        self.dec1 = nn.Linear(latent, hidden)
        self.dec2 = nn.Linear(hidden, n_inputs)

    def encode(self, x):
        h = torch.relu(self.enc(x))
        return self.mu(h), self.log_sigma(h)

    def decode(self, z):
        return self.dec2(torch.relu(self.dec1(z)))

    def forward(self, x, eps=None):
        """Training pass: returns (x_hat, mu, log_sigma); ``eps`` defaults to N(0, I) noise."""
        mu, log_sigma = self.encode(x)
        if eps is None:
            eps = torch.randn_like(mu)
        return self.decode(reparameterise(mu, log_sigma, eps)), mu, log_sigma


def vae_loss(x, x_hat, mu, log_sigma, beta: float = 1.0) -> torch.Tensor:
    """eq. (L_VAE) averaged over the batch: squared-error sum + beta * KL (beta = 1: paper)."""
    rec = torch.sum((x - x_hat) ** 2, dim=-1)
    return torch.mean(rec + beta * kl_std_normal(mu, log_sigma))


def _set_deterministic(mode: bool, warn_only: bool = False) -> None:
    # torch.use_deterministic_algorithms also sets torch._inductor.config.deterministic, and
    # importing inductor costs seconds; exohil never compiles, so only the eager switch
    # matters (torch is pinned, the private call is stable there; public API as fallback).
    setter = getattr(torch._C, "_set_deterministic_algorithms", None)
    if setter is None or "torch._inductor.config" in sys.modules:
        torch.use_deterministic_algorithms(mode, warn_only=warn_only)
    else:
        setter(mode, warn_only=warn_only)


@contextlib.contextmanager
def torch_determinism(seed: int, threads: int | None):
    """Seed torch, force deterministic kernels and (optionally) a thread count; restore after."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    old_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    try:
        torch.manual_seed(seed)
        _set_deterministic(True)
        if threads is not None:
            torch.set_num_threads(int(threads))
        yield
    finally:
        _set_deterministic(old_det, old_warn)
        torch.set_num_threads(old_threads)


def train_vae(x: np.ndarray, *, hidden: int, latent: int, epochs: int, batch_size: int,
              lr: float, beta: float, seed: int, threads: int | None = 1,
              progress=None) -> tuple[dict[str, np.ndarray], list[float]]:
    """Train a :class:`VAENet` on normalised, flattened windows ``x`` (n, d_in).

    Returns the weights as float64 numpy arrays (names as in :data:`WEIGHT_NAMES`) and the
    loss per epoch. Reproducible for a given seed (torch seeded, deterministic algorithms).
    """
    with torch_determinism(seed, threads):
        xt = torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32)
        net = VAENet(xt.shape[1], hidden, latent)
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        gen = torch.Generator().manual_seed(seed + 1)
        n = xt.shape[0]
        history = []
        for _ in range(epochs):
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for k in range(0, n, batch_size):
                xb = xt[perm[k:k + batch_size]]
                eps = torch.randn(xb.shape[0], latent, generator=gen)
                x_hat, mu, log_sigma = net(xb, eps)
                loss = vae_loss(xb, x_hat, mu, log_sigma, beta)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * xb.shape[0]
            history.append(total / n)
            if progress is not None:
                progress(1)
        weights = export_weights(net)
    return weights, history


WEIGHT_NAMES = ("enc_w", "enc_b", "mu_w", "mu_b", "ls_w", "ls_b",
                "dec1_w", "dec1_b", "dec2_w", "dec2_b")


def export_weights(net: VAENet) -> dict[str, np.ndarray]:
    """Weights as float64 arrays, matrices stored (d_in, d_out) so that ``y = x @ W + b``."""
    out = {}
    for name, layer in (("enc", net.enc), ("mu", net.mu), ("ls", net.log_sigma),
                        ("dec1", net.dec1), ("dec2", net.dec2)):
        out[f"{name}_w"] = layer.weight.detach().numpy().astype(np.float64).T.copy()
        out[f"{name}_b"] = layer.bias.detach().numpy().astype(np.float64).copy()
    return out


def net_from_weights(weights: dict[str, np.ndarray]) -> VAENet:
    """Rebuild a torch :class:`VAENet` from :func:`export_weights` arrays (float32)."""
    n_in, hidden = weights["enc_w"].shape
    latent = weights["mu_w"].shape[1]
    net = VAENet(n_in, hidden, latent)
    with torch.no_grad():
        for name, layer in (("enc", net.enc), ("mu", net.mu), ("ls", net.log_sigma),
                            ("dec1", net.dec1), ("dec2", net.dec2)):
            layer.weight.copy_(torch.as_tensor(weights[f"{name}_w"].T))
            layer.bias.copy_(torch.as_tensor(weights[f"{name}_b"]))
    return net


def pooled_mean_max(per_row: np.ndarray, k: int) -> np.ndarray:
    """Largest mean over runs of ``k`` consecutive rows: ``per_row`` (n, P) -> (n,)."""
    c = np.cumsum(per_row, axis=1)
    c = np.concatenate([np.zeros((c.shape[0], 1)), c], axis=1)
    return (c[:, k:] - c[:, :-k]).max(axis=1) / k


class NumpyVAE:
    """Deterministic score path of a trained VAE in numpy, one window at a time, no allocation.

    ``score(x)`` encodes ``x`` (d_in,) to ``mu``, decodes ``mu`` and returns the mean squared
    reconstruction error (eq. (s)); every intermediate lives in a buffer made here.

    ``pool = (n_points, k)`` (optional; a departure from eq. (s), see
    ``VAEDetector.score_pool_s``): the flattened window is time-major, ``n_points`` rows of
    ``d_in / n_points`` channels, and the score is the largest mean squared error over the
    ``n_points - k + 1`` runs of ``k`` consecutive rows instead of the mean over the whole
    window (``k = n_points`` gives eq. (s) again).
    """

    def __init__(self, weights: dict[str, np.ndarray], element_scale: np.ndarray | None = None,
                 pool: tuple[int, int] | None = None):
        self.w = {k: np.ascontiguousarray(weights[k], dtype=np.float64) for k in WEIGHT_NAMES}
        n_in, hidden = self.w["enc_w"].shape
        latent = self.w["mu_w"].shape[1]
        self.n_inputs = n_in
        # optional per-element scale of the error (sqrt of the channel weights, tiled over the
        # window): s = mean((scale * (x_hat - x))^2)
        self._scale = (None if element_scale is None
                       else np.ascontiguousarray(element_scale, dtype=np.float64))
        self._h1 = np.empty(hidden)
        self._mu = np.empty(latent)
        self._h2 = np.empty(hidden)
        self._xhat = np.empty(n_in)
        self.pool = None
        if pool is not None:
            P, k = (int(v) for v in pool)
            if not (P >= 1 and n_in % P == 0 and 1 <= k <= P):
                raise ValueError(f"NumpyVAE: pool (n_points={P}, k={k}) does not fit {n_in} "
                                 "inputs (need n_inputs % n_points == 0, 1 <= k <= n_points)")
            self.pool = (P, k)
            self._rows = self._xhat.reshape(P, n_in // P)      # a view: time x channel
            self._per_row = np.empty(P)
            self._csum = np.zeros(P + 1)                        # csum[0] stays 0
            self._csum_tail = self._csum[1:]          # views made once: a slice per call
            self._run = np.empty(P - k + 1)
            self._hi, self._lo = self._csum[k:], self._csum[:P - k + 1]
            self._pool_den = float(k * (n_in // P))

    def score(self, x: np.ndarray) -> float:
        """Score of one normalised flattened window ``x`` (d_in,), unchecked."""
        w = self.w
        h1, mu, h2, xhat = self._h1, self._mu, self._h2, self._xhat
        np.matmul(x, w["enc_w"], out=h1)
        np.add(h1, w["enc_b"], out=h1)
        np.maximum(h1, 0.0, out=h1)
        np.matmul(h1, w["mu_w"], out=mu)
        np.add(mu, w["mu_b"], out=mu)
        np.matmul(mu, w["dec1_w"], out=h2)
        np.add(h2, w["dec1_b"], out=h2)
        np.maximum(h2, 0.0, out=h2)
        np.matmul(h2, w["dec2_w"], out=xhat)
        np.add(xhat, w["dec2_b"], out=xhat)
        np.subtract(xhat, x, out=xhat)
        if self._scale is not None:
            np.multiply(xhat, self._scale, out=xhat)
        if self.pool is None:
            return float(np.dot(xhat, xhat)) / self.n_inputs
        np.multiply(xhat, xhat, out=xhat)
        np.add.reduce(self._rows, axis=1, out=self._per_row)
        np.add.accumulate(self._per_row, out=self._csum_tail)
        np.subtract(self._hi, self._lo, out=self._run)
        return float(np.maximum.reduce(self._run)) / self._pool_den

    def squared_errors(self, x: np.ndarray) -> np.ndarray:
        """Unscaled squared reconstruction errors (n, d_in) of windows ``x`` (n, d_in)."""
        w = self.w
        h1 = np.maximum(x @ w["enc_w"] + w["enc_b"], 0.0)
        mu = h1 @ w["mu_w"] + w["mu_b"]
        h2 = np.maximum(mu @ w["dec1_w"] + w["dec1_b"], 0.0)
        err = h2 @ w["dec2_w"] + w["dec2_b"] - x
        return err * err

    def score_batch(self, x: np.ndarray) -> np.ndarray:
        """Scores of many windows ``x`` (n, d_in) -> (n,) (allocates; for offline use)."""
        e = self.squared_errors(x)
        if self._scale is not None:
            e *= self._scale ** 2
        if self.pool is None:
            return np.mean(e, axis=1)
        return pooled_mean_max(e.reshape(e.shape[0], self.pool[0], -1).sum(axis=2),
                               self.pool[1]) / (e.shape[1] // self.pool[0])
