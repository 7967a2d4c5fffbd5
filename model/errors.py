"""Exception types for validation errors in model and scenario data files."""

from __future__ import annotations

from pathlib import Path

import tomllib

__all__ = ["ModelInputError", "ParameterError", "read_toml"]


class ModelInputError(ValueError):
    """A data file is malformed. The message is one line naming the file, the key and the expectation.

    Parameters
    ----------
    path : str or Path
        The offending file.
    key : str
        Dotted key inside the file, e.g. ``parameters.M.value``.
    expected : str
        What the key should have held.
    got : object, optional
        What it held; omitted from the message when not given.
    """

    def __init__(self, path: str | Path, key: str, expected: str, got: object = ...):
        self.path = str(path)
        self.key = key
        self.expected = expected
        self.got = got
        message = f"{self.path}: key '{key}': expected {expected}"
        if got is not ...:
            message += f", got {got!r}"
        super().__init__(message.replace("\n", " "))


class ParameterError(ModelInputError):
    """The EHA parameter file (``model/eha/eha.toml`` or ``--params FILE``) is invalid."""


def read_toml(path: str | Path, error: type[ModelInputError]) -> tuple[bytes, dict]:
    """The bytes and parsed content of a TOML data file.

    Parameters
    ----------
    path : str or Path
    error : type
        The :class:`ModelInputError` subclass to raise (it names the kind of file).

    Returns
    -------
    source : bytes
    data : dict

    Raises
    ------
    ModelInputError
        ``error`` with key ``(file)`` if the file is unreadable or not valid UTF-8 TOML.
    """
    path = Path(path)
    try:
        source = path.read_bytes()
    except OSError as exc:
        raise error(path, "(file)", "a readable TOML file", exc.strerror) from None
    try:
        return source, tomllib.loads(source.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(path, "(file)", "valid TOML", str(exc)) from None
