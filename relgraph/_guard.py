"""Old home of the command-line guards, kept until ``relgraph_vision`` imports the public ones.

Each name is re-exported from where it lives now: :mod:`relgraph.guard` (files, messages, the
debug switch) or :mod:`relgraph.cli` (exit statuses, argparse, the last resort).
"""

from __future__ import annotations

from relgraph.cli import (
    EXIT_BUG,
    EXIT_OK,
    EXIT_TARGET,
    EXIT_USAGE,
    OneLineParser,
    add_debug_option,
    last_resort,
)
from relgraph.guard import (
    DEBUG_ENV,
    InputError,
    check_output_path,
    debug_enabled,
    one_line,
    parse_json,
    quiet_stderr,
    read_json,
)

__all__ = [
    "DEBUG_ENV",
    "EXIT_BUG",
    "EXIT_OK",
    "EXIT_TARGET",
    "EXIT_USAGE",
    "InputError",
    "OneLineParser",
    "add_debug_option",
    "check_output_path",
    "debug_enabled",
    "last_resort",
    "one_line",
    "parse_json",
    "quiet_stderr",
    "read_json",
]
