"""The ``uavsar`` command: the typer app and one thin module per command (parse, call, map to an exit code)."""
