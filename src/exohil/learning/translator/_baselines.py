"""Baseline regressors of the task translator comparison (paper Tables II and III).

Every baseline maps a wearer's walking weights ``X`` (n_wearers, d_in) to their weights for
another task ``Y`` (n_wearers, d_out). Each is an sklearn estimator that tunes its own
hyper-parameters by cross-validation *inside the data given to* ``fit`` (``GridSearchCV`` over
an inner ``KFold`` of the training wearers): in the leave-one-wearer-out benchmark ``fit`` only
ever receives the training wearers, so the tuning is nested and the held-out wearer is never
seen. Inputs and targets are standardised inside the pipeline (statistics of the training
rows only). The inner CV score is the mean squared error over all outputs, i.e. the
Frobenius loss of eq. ``littile_loss_function`` averaged over wearers.

The paper does not give the baselines' hyper-parameters; the grids below are ours, chosen
small enough for a 2-core machine. ``quick=True`` (``--quick``, a smoke run) shrinks them
further and fixes the boosting learners' hyper-parameters (a single candidate is fitted
directly, without inner CV).

Departure, for speed: the learners that fit one output at a time (XGBoost with one tree per
output, gradient boosting and SVR through ``MultiOutputRegressor``) are fitted to the
principal components of the standardised targets rather than to the d_out raw coordinates.
With n training wearers the centred targets have rank <= n - 1 << d_out, so the projection is
lossless on the training set; predictions are mapped back through the same components.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.compose import TransformedTargetRegressor
from sklearn.decomposition import PCA
from sklearn.ensemble import GradientBoostingRegressor
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel
from sklearn.linear_model import Ridge
from sklearn.model_selection import GridSearchCV, KFold
from sklearn.multioutput import MultiOutputRegressor
from sklearn.neighbors import KNeighborsRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVR

from exohil.errors import DataError, ParameterError

BASELINES: tuple[str, ...] = ("ridge", "knn", "gpr", "xgboost", "gboost", "svm", "mean")

__all__ = ["BASELINES", "MeanPredictor", "TunedRegressor", "check_xy", "make_baseline"]


def check_xy(X, Y=None, *, what: str = "weights"):
    """Validate a design matrix (and targets): 2-D, finite, same number of rows.

    Returns float64 copies. Raises :class:`DataError` on NaN/inf or bad shapes.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise DataError(f"input {what} must be 2-D (n_wearers, n_features), got shape "
                        f"{X.shape}")
    if not np.all(np.isfinite(X)):
        rows = np.unique(np.nonzero(~np.isfinite(X))[0]).tolist()
        raise DataError(f"input {what} contain NaN/inf (rows {rows[:10]})",
                        fix="re-encode those wearers' trials or leave them out")
    if Y is None:
        return X
    Y = np.asarray(Y, dtype=np.float64)
    if Y.ndim != 2 or Y.shape[0] != X.shape[0]:
        raise DataError(f"target {what} must be 2-D with {X.shape[0]} rows, got shape "
                        f"{Y.shape}")
    if not np.all(np.isfinite(Y)):
        rows = np.unique(np.nonzero(~np.isfinite(Y))[0]).tolist()
        raise DataError(f"target {what} contain NaN/inf (rows {rows[:10]})",
                        fix="re-encode those wearers' trials or leave them out")
    return X, Y


class MeanPredictor(RegressorMixin, BaseEstimator):
    """Predict the training wearers' mean weights: the paper's "normative" trajectory.

    The floor every translator must beat to count.
    """

    def fit(self, X, Y):
        X, Y = check_xy(X, Y)
        self.mean_ = Y.mean(axis=0)
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X):
        X = check_xy(X)
        return np.broadcast_to(self.mean_, (X.shape[0], self.mean_.size)).copy()


class TunedRegressor(RegressorMixin, BaseEstimator):
    """A baseline: standardise X and Y, then tune ``name``'s grid by inner K-fold CV.

    Parameters
    ----------
    name : str
        One of ``ridge, knn, gpr, xgboost, gboost, svm``.
    seed : int
        Seeds the inner CV split and the stochastic learners.
    quick : bool
        Smaller grids and ensembles (for ``--quick`` and tests).
    inner_folds : int
        Folds of the inner CV (capped by the number of training wearers).

    Attributes
    ----------
    search_ : GridSearchCV or Pipeline
        The fitted search (the fitted pipeline when the grid has a single candidate).
    best_params_ : dict
        What the inner CV chose.
    """

    def __init__(self, name: str = "ridge", seed: int = 0, quick: bool = False,
                 inner_folds: int = 3):
        self.name = name
        self.seed = seed
        self.quick = quick
        self.inner_folds = inner_folds

    def fit(self, X, Y):
        X, Y = check_xy(X, Y)
        n = X.shape[0]
        if n < 3:
            raise DataError(f"{self.name}: inner cross-validation needs at least 3 training "
                            f"wearers, got {n}")
        est, grid = _estimator_and_grid(self.name, self.seed, self.quick, n)
        if self.name in _PER_OUTPUT:
            # n << d: the standardised training targets span at most n - 1 directions, so
            # projecting them on their principal components loses nothing on the training
            # set and cuts the per-output learners from d_out to <= n - 1 fits.
            y_tf = Pipeline([("s", StandardScaler()),
                             ("pca", PCA(n_components=1.0 - 1e-9, svd_solver="full"))])
        else:
            y_tf = StandardScaler()
        model = Pipeline([("x", StandardScaler()),
                          ("reg", TransformedTargetRegressor(regressor=est, transformer=y_tf,
                                                             check_inverse=False))])
        grid = {f"reg__regressor__{k}": v for k, v in grid.items()}
        cv = KFold(n_splits=min(int(self.inner_folds), n), shuffle=True,
                   random_state=int(self.seed))
        if all(len(v) == 1 for v in grid.values()):
            # One candidate (quick mode): nothing to tune, fit it directly.
            self.search_ = model.set_params(**{k: v[0] for k, v in grid.items()}).fit(X, Y)
            self.best_params_ = {k.split("__")[-1]: v[0] for k, v in grid.items()}
        else:
            self.search_ = GridSearchCV(model, grid, cv=cv, scoring="neg_mean_squared_error",
                                        n_jobs=1, refit=True, error_score="raise")
            self.search_.fit(X, Y)
            self.best_params_ = {k.split("__")[-1]: v
                                 for k, v in self.search_.best_params_.items()}
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X):
        X = check_xy(X)
        out = self.search_.predict(X)
        return np.asarray(out, dtype=np.float64).reshape(X.shape[0], -1)


# Learners fitted one output at a time, run on the principal components of the targets.
_PER_OUTPUT = ("xgboost", "gboost", "svm")


def _estimator_and_grid(name: str, seed: int, quick: bool, n_train: int):
    # Largest training set of the inner CV: bounds the KNN neighbour count.
    if name == "ridge":
        return Ridge(), {"alpha": list(np.logspace(-2, 3, 6 if quick else 11))}
    if name == "knn":
        inner_train = max(1, n_train - int(np.ceil(n_train / 3)))
        ks = [k for k in ((1, 3) if quick else (1, 2, 3, 5)) if k <= inner_train]
        return KNeighborsRegressor(), {"n_neighbors": ks, "weights": ["uniform", "distance"]}
    if name == "gpr":
        # Kernel hyper-parameters by marginal likelihood (training rows only); the kernel
        # family by the inner CV.
        def kern(base):
            return ConstantKernel(1.0, (1e-2, 1e2)) * base + WhiteKernel(0.1, (1e-4, 1e1))
        kernels = [kern(RBF(10.0, (1e-1, 1e3))), kern(Matern(10.0, (1e-1, 1e3), nu=1.5))]
        return (GaussianProcessRegressor(normalize_y=False, random_state=seed),
                {"kernel": kernels})
    if name == "xgboost":
        import xgboost
        est = xgboost.XGBRegressor(n_estimators=30 if quick else 60, learning_rate=0.1,
                                   max_depth=2, subsample=1.0, reg_lambda=1.0,
                                   tree_method="hist", n_jobs=1, random_state=seed,
                                   verbosity=0)
        grid = ({"learning_rate": [0.3]} if quick else
                {"max_depth": [1, 2], "learning_rate": [0.1, 0.3]})
        return est, grid
    if name == "gboost":
        est = MultiOutputRegressor(GradientBoostingRegressor(
            n_estimators=30 if quick else 50, max_depth=2, subsample=1.0,
            random_state=seed))
        grid = {"estimator__learning_rate": [0.1] if quick else [0.1, 0.3]}
        return est, grid
    if name == "svm":
        est = MultiOutputRegressor(SVR(kernel="rbf", gamma="scale", epsilon=0.1))
        grid = ({"estimator__C": [1.0, 10.0]} if quick else
                {"estimator__C": [0.3, 1.0, 3.0, 10.0],
                 "estimator__kernel": ["rbf", "linear"]})
        return est, grid
    raise ParameterError(f"unknown baseline {name!r}; use one of {', '.join(BASELINES)}")


def make_baseline(name: str, seed: int = 0, quick: bool = False):
    """A fresh, unfitted baseline estimator by name (``mean`` is :class:`MeanPredictor`)."""
    if name == "mean":
        return MeanPredictor()
    if name not in BASELINES:
        raise ParameterError(f"unknown baseline {name!r}; use one of {', '.join(BASELINES)}")
    return clone(TunedRegressor(name=name, seed=seed, quick=quick))
