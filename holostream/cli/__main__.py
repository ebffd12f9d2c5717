"""``python -m holostream.cli``: the ``holostream`` command."""

from holostream.cli import run

run()
