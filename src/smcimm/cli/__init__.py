"""Command line of ``python -m smcimm``: the parser, ``reproduce`` and the other subcommands."""
