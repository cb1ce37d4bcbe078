"""The errors every floor of rwip raises, in one place and one format.

A configuration problem is one line naming the key and what is wrong with it::

    config error: ocp.dt: must be > 0 (got -1)

:class:`ConfigError` builds that line from the key and the message, so no module writes
the prefix by hand and none imports the configuration schema just to raise.
:class:`DataError` names the file, folder or column a stage could not use.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value is wrong.

    Parameters
    ----------
    key : str
        Dotted configuration key, e.g. ``"ocp.dt"`` (``"config"`` for the whole file).
    message : str
        What is wrong and what is allowed, without the key.

    Examples
    --------
    >>> str(ConfigError("ocp.dt", "must be > 0 (got -1)"))
    'config error: ocp.dt: must be > 0 (got -1)'
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"config error: {key}: {message}")

    def __reduce__(self):  # Dask pickles a worker's exception with the constructor's arguments
        return type(self), (self.key, self.message)


class DataError(RuntimeError):
    """A stage's input data is missing, damaged or inconsistent; the message names the file or column."""


__all__ = ["ConfigError", "DataError"]
