"""Exception types. Each names what went wrong, where (file, line, column) and the fix."""

from __future__ import annotations


class ExohilError(Exception):
    """Base class of every error exohil raises on purpose."""


class DataError(ExohilError, ValueError):
    """Bad input data. ``path``, ``line`` and ``column`` locate it when known."""

    def __init__(self, message: str, *, path=None, line: int | None = None,
                 column: str | None = None, fix: str | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        self.fix = fix
        where = []
        if self.path is not None:
            where.append(self.path)
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column!r}")
        text = (": ".join([", ".join(where), message]) if where else message)
        if fix:
            text += f" Fix: {fix}"
        super().__init__(text)


class MissingColumnError(DataError):
    """A required column is absent or misnamed."""


class NaNRunError(DataError):
    """A run of NaN values longer than can be bridged."""


class TimeAxisError(DataError):
    """Time is non-monotonic, duplicated, or missing."""


class UnitError(DataError):
    """Values outside the physiological range for the declared unit (e.g. degrees as radians)."""


class EmptyFileError(DataError):
    """An empty or truncated file."""


class UnknownTaskError(DataError):
    """A task name that is not one of :data:`exohil.data.TASKS`."""


class UnknownWearerError(DataError):
    """A wearer that is not in the dataset."""


class FormatError(DataError):
    """A file that is not in the expected format or version."""


class ParameterError(ExohilError, ValueError):
    """A non-physical or out-of-range parameter (negative mass, K <= 0, dt too large...)."""


class ModelMismatchError(ExohilError, ValueError):
    """A trained model whose features, kernels or layout do not match its use."""


class SafetyFault(ExohilError, RuntimeError):
    """A fault the safety layer reacted to (raised only outside the 1 kHz loop)."""


class StateFileError(ExohilError, ValueError):
    """A corrupt or incompatible saved optimiser/session state."""


class ConfigError(DataError):
    """A study config (TOML file, preset or ``--set``) with an unknown key or a bad value;
    ``path`` says where the key was set."""
