"""One module per ``gtsam-mamd`` command, each with ``register(subparsers)``; :mod:`.options` holds what
they share (the parser made from the command function's docstring, the common options)."""
