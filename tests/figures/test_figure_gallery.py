"""docs/gallery.md: every figure with its question and reading, from the captions in code (one source),
and the ``gallery`` command that writes it."""

from __future__ import annotations

import re

import pytest

from smcimm.cli.main import main
from smcimm.figures.captions import CAPTIONS, REPORT_CAPTIONS
from smcimm.figures.gallery import GALLERY_COMMAND, GALLERY_FILE, IMAGE_DIR, gallery_markdown
from smcimm.figures.paper import FIGURE_FILES
from smcimm.figures.sliding import SLIDING_FIGURE_FILE
from smcimm.io import resources
from tests.cli.test_cli_main import _write_scenario

DOCS = resources.output_dir() / "docs"


def test_committed_gallery_is_what_the_command_writes():
    """The markdown depends on the captions only: regenerated without simulating, it must be the file
    committed (else run the command)."""
    committed = (DOCS / GALLERY_FILE).read_text(encoding="utf-8")
    assert committed == gallery_markdown(), f"docs/{GALLERY_FILE} is stale: run {GALLERY_COMMAND}"


def test_every_image_the_gallery_shows_is_there():
    text = (DOCS / GALLERY_FILE).read_text(encoding="utf-8")
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(images) == len(CAPTIONS) + len(REPORT_CAPTIONS)
    for image in images:
        assert (DOCS / image).is_file(), image


def test_every_figure_drawn_has_one_caption_with_a_question_and_a_one_line_reading():
    stems = {name.removesuffix(".png") for name in (*FIGURE_FILES.values(), SLIDING_FIGURE_FILE)}
    assert stems == {c.stem for c in CAPTIONS.values()}
    for caption in (*CAPTIONS.values(), *REPORT_CAPTIONS.values()):
        assert caption.question.endswith("?") and caption.question.count("?") == 1, caption.stem
        assert "\n" not in caption.reading and caption.reading.endswith("."), caption.stem
    text = gallery_markdown()
    for caption in (*CAPTIONS.values(), *REPORT_CAPTIONS.values()):
        assert f"**Reading.** {caption.reading}\n" in text and f"*{caption.question}*" in text


@pytest.mark.parametrize("fmt", ["png", pytest.param("svg", marks=pytest.mark.slow)])  # svg: slow run
def test_gallery_command_writes_the_images_and_the_markdown(tmp_path, fmt):
    from smcimm.sim.scenario import load_scenario

    scenario = _write_scenario(tmp_path / "short.toml")
    out = tmp_path / "docs"
    args = ["gallery", "--scenario", scenario, "--backend", "reference", "--out", str(out), "--format", fmt]
    assert main([*args, "--dpi", "40"]) == 0
    name = load_scenario(scenario).name
    assert (out / GALLERY_FILE).read_text(encoding="utf-8") == gallery_markdown(fmt, name, 0)
    assert sorted(p.name for p in (out / IMAGE_DIR).iterdir()) == sorted(
        f"{c.stem}.{fmt}" for c in CAPTIONS.values()
    )
