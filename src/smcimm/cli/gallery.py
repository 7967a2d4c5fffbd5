"""The ``gallery`` subcommand (registered in :mod:`smcimm.cli.main`): simulate seed 0 of a scenario and
write ``docs/gallery.md`` with every figure (:mod:`smcimm.figures.gallery`) and the images beside it."""

from __future__ import annotations

import argparse
from pathlib import Path

from smcimm.cli import commands as subcommands
from smcimm.io import resources
from smcimm.io.output_paths import check_output_dir
from smcimm.sim.scenario import load_scenario
from smcimm.sim.simulate import controller_setup, get_backend, simulate
from smcimm.sim.variant_trees import generate_variant, needs_variant

__all__ = ["HELP", "DEFAULT_DOCS", "add_gallery_arguments", "gallery"]

HELP = (
    "draw every figure of seed 0 into docs/gallery/ and write docs/gallery.md (each figure, its "
    "question and reading, from the figures' captions)"
)
DEFAULT_DOCS = resources.output_dir() / "docs"


def add_gallery_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``python -m smcimm gallery``."""
    subcommands.add_scenario_argument(parser)
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_DOCS,
        metavar="DIR",
        help="documentation directory: gallery.md and the images in gallery/ (default: %(default)s)",
    )
    subcommands.add_backend_argument(parser)
    subcommands.add_no_build_argument(parser)
    subcommands.add_figure_arguments(parser)


def gallery(args: argparse.Namespace) -> int:
    """``gallery``: one seed (0) of the scenario, its figures and the gallery's markdown."""
    # matplotlib: loaded only when the gallery is drawn (the CLI imports this module at start)
    from smcimm.figures.gallery import write_gallery

    check_output_dir(args.out)
    scenario = load_scenario(args.scenario)
    backend = get_backend(args.backend, **subcommands.backend_options(args.backend, args))
    setup = controller_setup(scenario, generate_variant(scenario) if needs_variant(scenario) else None)
    timeseries = simulate(scenario, 0, backend=backend, setup=setup)
    options = subcommands.figure_options(args)
    written = write_gallery(
        timeseries,
        scenario.matrices.mode_names,
        scenario.time.sample_time,
        args.out,
        scenario.name,
        seed=0,
        fmt=options.fmt,
        dpi=options.dpi,
    )
    print(f"wrote {len(written)} files to {args.out}")
    return 0
