"""``python -m harness.cli``: the ``uavsar`` command."""

from harness.cli.main import main

main()
