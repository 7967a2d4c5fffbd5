"""The README and docs/ as a new user meets them: every relative link resolves, the install commands
start with a virtual environment, and the firmware make snippet, run as written, builds the
controller without writing into generated/ (so ``python -m codegen --check`` stays clean)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPOSITORY = next(p for p in Path(__file__).resolve().parents if (p / "pyproject.toml").is_file())
README = REPOSITORY / "README.md"
PAGES = [README, *sorted((REPOSITORY / "docs").glob("*.md"))]

_FENCE = re.compile(r"^( *)```(\w*)\n(.*?)^\1```", re.S | re.M)
_INLINE_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]\n]*\]\(([^)\s]+)\)")


def _blocks(path: Path, language: str) -> list[str]:
    """The fenced code blocks of ``path`` in ``language``, dedented as a reader copies them."""
    return [
        textwrap.dedent(body) for _, lang, body in _FENCE.findall(path.read_text("utf-8")) if lang == language
    ]


def _prose(text: str) -> str:
    """``text`` without fenced blocks and inline code, where ``[x](y)`` is not a link."""
    return _INLINE_CODE.sub("", _FENCE.sub("", text))


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors of ``path``: lower case, punctuation dropped, spaces as hyphens,
    ``-1``, ``-2`` ... on repeated headings."""
    seen: dict[str, int] = {}
    for line in _FENCE.sub("", path.read_text("utf-8")).splitlines():
        heading = re.match(r"#{1,6} +(.*?) *#* *$", line)
        if not heading:
            continue
        slug = re.sub(r"[^\w\- ]", "", heading.group(1).replace("`", "").lower()).replace(" ", "-")
        seen[slug] = seen.get(slug, -1) + 1
        if seen[slug]:
            seen[f"{slug}-{seen[slug]}"] = 0
    return set(seen)


def _links() -> list[tuple[str, Path, str]]:
    links = []
    for page in PAGES:
        for target in _LINK.findall(_prose(page.read_text("utf-8"))):
            if not re.match(r"[a-z]+:", target):
                links.append((f"{page.relative_to(REPOSITORY)} -> {target}", page, target))
    return links


LINKS = _links()


def test_the_pages_have_links_to_check():
    """The link pattern finds the README's links into docs/ (a pattern that matched nothing would pass
    every case below vacuously)."""
    assert any(page == README and target.startswith("docs/") for _, page, target in LINKS)


@pytest.mark.parametrize(("page", "target"), [link[1:] for link in LINKS], ids=[link[0] for link in LINKS])
def test_relative_link_points_to_an_existing_file_and_heading(page, target):
    path, _, anchor = target.partition("#")
    resolved = (page.parent / path).resolve() if path else page
    assert resolved.exists(), f"{page.name}: {target} -> {resolved} does not exist"
    if anchor and resolved.suffix == ".md":
        assert anchor in _anchors(resolved), f"{page.name}: no heading #{anchor} in {resolved.name}"


def test_readme_install_commands_start_in_a_virtual_environment(tmp_path):
    """The first shell block creates and activates a venv before any pip install, holds CI's test
    command (``.ci/run``), and its venv line works as written under sh."""
    lines = [line.split("#")[0].strip() for line in _blocks(README, "sh")[0].splitlines()]
    venv_line = "python3 -m venv .venv && . .venv/bin/activate"
    assert lines[0] == venv_line
    assert 'pip install -e ".[test]" && pytest' in lines
    if shutil.which("python3") is None:
        pytest.skip("no python3 on PATH")
    result = subprocess.run(
        ["sh", "-c", f'{venv_line} && python -c "import sys; print(sys.prefix)"'],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert Path(result.stdout.strip()).resolve() == (tmp_path / ".venv").resolve()


_MAIN = """
int main(void)
{
    const double x0[3] = {0.071675, 0.0, 0.0};
    double u;
    if (controller_start(x0) != SMCIMM_OK) return 1;
    u = controller_tick(x0, x0, x0);
    return u == u ? 0 : 2; /* not NaN */
}
"""

_SNIPPET_PAGES = [page for page in PAGES if _blocks(page, "make")]


def test_the_make_snippets_are_found():
    assert {README.name, "firmware.md"} <= {page.name for page in _SNIPPET_PAGES}


@pytest.mark.parametrize("page", _SNIPPET_PAGES, ids=lambda page: page.name)
def test_make_snippet_as_written_builds_outside_generated_and_check_stays_clean(page, tmp_path):
    """The page's make snippet, with ``path/to/generated`` pointing at a copy of generated/, links the
    page's C example into firmware.elf; the copy gains no file and ``python -m codegen --check`` passes
    on it."""
    if shutil.which("make") is None or shutil.which("cc") is None:
        pytest.skip("no make or cc")
    (snippet,) = _blocks(page, "make")
    (example,) = [block for block in _blocks(page, "c") if '#include "smcimm_embedded.h"' in block]
    generated = tmp_path / "generated"
    shutil.copytree(REPOSITORY / "generated", generated)
    before = sorted(p.relative_to(generated) for p in generated.rglob("*"))
    project = tmp_path / "project"
    project.mkdir()
    assert "path/to/generated/" in snippet
    (project / "Makefile").write_text(snippet.replace("path/to/generated", str(generated)))
    (project / "main.c").write_text(example + _MAIN)
    build = subprocess.run(["make", "firmware.elf"], cwd=project, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    assert subprocess.run([str(project / "firmware.elf")], timeout=60).returncode == 0
    assert list((project / "build" / "smcimm").glob("*.o")), "objects not in the build directory"
    assert sorted(p.relative_to(generated) for p in generated.rglob("*")) == before
    check = subprocess.run(
        [sys.executable, "-m", "codegen", "--check", "--out", str(generated)],
        cwd=REPOSITORY,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert check.returncode == 0, check.stdout + check.stderr
