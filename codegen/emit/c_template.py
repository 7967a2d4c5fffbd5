"""C templates: the ``.c``/``.h``/``.mk``/``.cmake`` files under ``codegen/emit/templates/``, filled in by
name.

A template is C text with ``${name}`` placeholders (:class:`string.Template`; ``$$`` is a literal ``$``);
the build-system fragments (``.mk``, ``.cmake``), whose languages use ``$`` themselves, take ``@name@``
placeholders instead, as CMake's ``configure_file`` does. :func:`render` substitutes every placeholder
and refuses a missing or an unused value, so a renamed placeholder cannot silently drop text from a
generated file.
"""

from __future__ import annotations

import string
from pathlib import Path

__all__ = ["TEMPLATE_DIR", "TemplateError", "template_files", "render"]

#: Directory of the C templates (shipped as package data).
TEMPLATE_DIR = Path(__file__).resolve().parent / "templates"


class _AtTemplate(string.Template):
    """``@name@`` placeholders (no escape: ``@`` occurs nowhere else in these fragments)."""

    delimiter = "@"
    pattern = r"@(?:(?P<escaped>@)|(?P<named>[_a-z][_a-z0-9]*)@|(?P<braced>(?!))|(?P<invalid>))"


#: Template class by file suffix.
_TEMPLATE_CLASSES = {".mk": _AtTemplate, ".cmake": _AtTemplate}


class TemplateError(ValueError):
    """A template is missing, or its placeholders do not match the values given."""


def template_files() -> list[Path]:
    """Every template, sorted (inputs of the source hash)."""
    return sorted(p for p in TEMPLATE_DIR.iterdir() if p.is_file())


def render(template_name: str, /, **values: object) -> str:
    """Text of template ``name`` with every ``${placeholder}`` replaced by ``str(values[placeholder])``.

    Parameters
    ----------
    template_name : str
        File name under :data:`TEMPLATE_DIR`, e.g. ``"smcimm_embedded.h"``.
    **values
        One value per placeholder of the template.

    Returns
    -------
    str

    Raises
    ------
    TemplateError
        The template does not exist, a placeholder has no value, or a value has no placeholder.
    """
    path = TEMPLATE_DIR / template_name
    try:
        template = _TEMPLATE_CLASSES.get(path.suffix, string.Template)(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TemplateError(f"{path}: cannot read the template ({exc.strerror})") from exc
    wanted = set(template.get_identifiers())
    if not template.is_valid():
        raise TemplateError(f"{path}: malformed placeholder (write $$ for a literal $)")
    missing, unused = sorted(wanted - set(values)), sorted(set(values) - wanted)
    if missing or unused:
        raise TemplateError(
            f"{path}: placeholders without a value {missing}, values without a placeholder {unused}"
        )
    return template.substitute({k: str(v) for k, v in values.items()})
