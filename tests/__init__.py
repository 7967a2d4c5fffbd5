"""The test suite, one folder per package of the tree (``cli/`` tests ``smcimm.cli``, ``codegen/emit/``
tests ``codegen.emit``, ...). Every folder is a package (``tests.sim``, ``tests.codegen.emit``) so that
pytest imports a test as ``tests.<folder>.<file>`` with the checkout's root on ``sys.path``: bare folders
named ``model``, ``codegen`` or ``control`` on the path would shadow the project's packages and
python-control. Shared helpers: ``tests.conftest`` (fixtures, scenarios), ``tests.controller_cases``,
``tests.paper_values``."""
