"""``python -m relgraph_vision``: the same command line as ``relgraph-vision``.

See :mod:`relgraph_vision.cli` for the subcommands.
"""

import sys

try:  # Ctrl-C while the command line loads is exit 130 and one line, as it is later
    from relgraph_vision.cli import main
except KeyboardInterrupt:
    print("relgraph-vision: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

raise SystemExit(main())
