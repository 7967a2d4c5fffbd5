"""Exception types for validation errors in model and scenario data files."""

from __future__ import annotations

import re
from pathlib import Path

import tomllib

__all__ = ["ModelInputError", "ParameterError", "read_toml", "parse_toml"]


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
    line, column : int, optional
        1-based position in the file (a syntax error), written ``FILE, line LINE, column COLUMN:``.
    """

    def __init__(
        self,
        path: str | Path,
        key: str,
        expected: str,
        got: object = ...,
        *,
        line: int | None = None,
        column: int | None = None,
    ):
        self.path = str(path)
        self.key = key
        self.expected = expected
        self.got = got
        self.line = line
        self.column = column
        where = self.path
        if line is not None:
            where += f", line {line}" + (f", column {column}" if column is not None else "")
        message = f"{where}: key '{key}': expected {expected}"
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
        ``error`` with key ``(file)`` if the file is unreadable, else as :func:`parse_toml`.
    """
    path = Path(path)
    try:
        source = path.read_bytes()
    except OSError as exc:
        raise error(path, "(file)", "a readable TOML file", exc.strerror) from None
    return source, parse_toml(path, source, error)


def parse_toml(path: str | Path, source: bytes, error: type[ModelInputError]) -> dict:
    """The parsed content of the TOML bytes ``source`` of the file ``path``.

    Raises
    ------
    ModelInputError
        ``error`` if ``source`` is not UTF-8 (key ``(file)``, the line and column of the first bad
        byte) or not TOML: then the line and column where the parser stopped, the dotted key being
        read there (``(file)`` if none can be told), what TOML expects there in plain words with the
        parser's own message, and the offending line.
    """
    try:
        text = source.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = source.count(b"\n", 0, exc.start) + 1
        column = exc.start - (source.rfind(b"\n", 0, exc.start) + 1) + 1
        raise error(
            path, "(file)", "UTF-8 text", f"byte 0x{source[exc.start]:02x}", line=line, column=column
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message, line, column = _decode_position(exc, text)
        lines = text.splitlines()
        got = _shorten(lines[line - 1].strip()) if line <= len(lines) else "the end of the file"
        raise error(
            path,
            _key_at(lines, line, column) or "(file)",
            f"valid TOML: {_plain_words(message)} (parser: {message[:1].lower()}{message[1:]})",
            got,
            line=line,
            column=column,
        ) from None


#: tomllib's messages (the common ones) and what they ask for, in plain words.
_PLAIN_WORDS = (
    (
        "Unclosed inline table",
        "',' or '}' after each value of an inline table { ... }",
    ),
    ("Unclosed array", "',' or ']' after each value of an array [ ... ]"),
    (
        "Expected newline or end of document after a statement",
        "nothing but a # comment after a value on its line",
    ),
    ("Invalid value", 'a value: a number, a "string", true or false, an array [ ] or an inline table { }'),
    ("Cannot overwrite a value", "every key set only once"),
    ("Cannot declare", "every [table] declared only once"),
    ("Unterminated string", "a string closed by its quote on the same line"),
    ("Expected '=' after a key", "'=' between the key and its value"),
    ("Invalid statement", "a line holding key = value, a [table] header or a # comment"),
    ("Invalid initial character for a key part", "a key: letters, digits, '_' and '-', or a \"quoted\" key"),
    ("Expected ']' at the end of a table declaration", "']' closing the [table] header"),
    ("Illegal character '\\n'", "a string closed by its quote on the same line"),
    ("Illegal character", "no control character (other than a tab) in a string or a comment"),
)
#: The position tomllib appends to its message (before Python 3.14 it has no attributes for it).
_POSITION = re.compile(r"\s*\((?:at line (\d+), column (\d+)|at end of document)\)\s*$")
#: A TOML line as tokens: a string, a comment, a bracket, ',' or '=', or a run of anything else.
_TOKEN = re.compile(r"\"(?:[^\"\\]|\\.)*\"?|'[^']*'?|#.*|[{}\[\],=]|[^\s{}\[\],=#\"']+")
_HEADER = re.compile(r"\s*\[\[?([^\[\]]+)\]\]?\s*(#.*)?$")


def _decode_position(exc: tomllib.TOMLDecodeError, text: str) -> tuple[str, int, int]:
    """tomllib's message without its position, and the 1-based line and column it points at."""
    message, line, column = (getattr(exc, name, None) for name in ("msg", "lineno", "colno"))
    if message is None or line is None or column is None:
        full = str(exc)
        match = _POSITION.search(full)
        message = full[: match.start()] if match else full
        if match and match.group(1):
            line, column = int(match.group(1)), int(match.group(2))
        else:  # at the end of the document
            lines = text.splitlines() or [""]
            line, column = len(lines), len(lines[-1]) + 1
    return message, line, column


def _plain_words(message: str) -> str:
    return next((plain for start, plain in _PLAIN_WORDS if message.startswith(start)), "a TOML statement")


def _shorten(text: str, limit: int = 100) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _unquote(key: str) -> str:
    return ".".join(part.strip().strip("\"'") for part in key.split("."))


def _key_at(lines: list[str], line: int, column: int) -> str | None:
    """The dotted key being read at ``line``:``column`` (1-based): the [table] header above it, the keys
    of the brackets open there (a value spanning lines, an inline table) and the key assigned last."""
    table, open_keys, last = "", [], None
    for number, content in enumerate(lines[:line], start=1):
        limit = column - 1 if number == line else len(content)
        if not open_keys and content.lstrip().startswith("["):
            header = _HEADER.match(content)
            if header is None or number == line:  # a broken header, or the error in a header
                return None if header is None else _unquote(header.group(1))
            table, last = _unquote(header.group(1)), None
            continue
        first = True
        for match in _TOKEN.finditer(content):
            token = match.group(0)
            if match.start() >= limit or token.startswith("#"):
                break
            if token == "=":
                pass
            elif token in "{[":
                open_keys.append(last)
                last = None
            elif token in "}]":
                if open_keys:
                    open_keys.pop()
                last = None
            elif token == ",":
                last = None
            elif first and not open_keys or _next_is_equals(content, match.end()):
                last = _unquote(token)  # a key: first on its line, or followed by '='
            first = False
        if not open_keys and number < line:
            last = None  # the statement ended with its line
    parts = [table, *open_keys, last]
    return ".".join(part for part in parts if part) or None


def _next_is_equals(content: str, position: int) -> bool:
    return content[position:].lstrip().startswith("=")
