"""``python -m relgraph``: the ``relgraph`` command line.

See :mod:`relgraph.cli` and docs/cli.md.
"""

import sys

if __name__ == "__main__":
    try:  # Ctrl-C while the command line loads is exit 130 and one line, as it is later
        from relgraph.cli import main
    except KeyboardInterrupt:
        print("relgraph: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(main())
