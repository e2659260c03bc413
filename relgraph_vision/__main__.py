"""``python -m relgraph_vision``: the same command line as ``relgraph-vision``.

See :mod:`relgraph_vision.cli` for the subcommands.
"""

from relgraph_vision.cli import main

raise SystemExit(main())
