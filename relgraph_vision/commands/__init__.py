"""The subcommands of ``relgraph-vision``, one module each (``configure_NAME`` / ``run_NAME``)."""
