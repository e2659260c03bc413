"""``python -m relgraph``: the ``relgraph`` command line.

See :mod:`relgraph.cli` and docs/cli.md.
"""

import sys

from relgraph.cli import main

if __name__ == "__main__":
    sys.exit(main())
