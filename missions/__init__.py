"""MAVSDK mission scripts: each is ``async def run(drone, ctx)`` plus ``main()`` for ``--url``.

`load` takes one of the built-in names (``MISSIONS``), the path of a user's own mission file
(any ``.py`` file that defines ``async def run(drone, ctx)``, the same contract as the built-in
ones, with its own ``CHECKS`` and ``DEFAULTS`` if it has them, else `DEFAULT_CHECKS` and no
parameters), or a QGroundControl plan (``.plan``, :mod:`missions.plan`).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from pathlib import Path
from types import ModuleType

MISSIONS = ("lateral_pass", "hover", "altitude_steps", "yaw_rotation", "box")

MAX_MISSION_FILE_BYTES = 1_000_000
"""A mission file is a script; a megabyte of Python is not one."""


class MissionFileError(ValueError):
    """A file given as a mission that is not one (missing, unreadable, no ``async def run(drone, ctx)``)."""


def load(name: str | Path) -> ModuleType:
    """The mission module ``name``: one of ``MISSIONS``, or a ``.py`` file that defines a mission.

    Raises ValueError for an unknown name, `MissionFileError` for a file that is not a mission.
    """
    text = str(name)
    if text in MISSIONS:
        return importlib.import_module(f"missions.{text}")
    if text.endswith(".plan"):
        from missions.plan import load_plan

        return load_plan(text)
    if text.endswith(".py") or "/" in text or Path(text).suffix:
        return load_file(Path(text))
    raise ValueError(f"unknown mission {text!r}; known: {', '.join(MISSIONS)}, or a mission file PATH.py")


def load_file(path: Path) -> ModuleType:
    """Import the user's mission file ``path`` and check that it is a mission.

    The module gets ``DEFAULTS`` (``{}``) and ``CHECKS`` (`DEFAULT_CHECKS`) when it defines none.
    """
    from missions.common import DEFAULT_CHECKS

    p = Path(path).expanduser()
    if p.suffix != ".py":
        raise MissionFileError(f"{p}: a mission file is a Python file (.py) defining async def run(drone, ctx)")
    if not p.is_file():
        raise MissionFileError(f"{p}: no such mission file")
    if p.stat().st_size > MAX_MISSION_FILE_BYTES:
        raise MissionFileError(f"{p}: {p.stat().st_size} bytes; a mission file is at most {MAX_MISSION_FILE_BYTES}")
    p = p.resolve()
    mod_name = "uavsar_user_mission_" + hashlib.sha1(str(p).encode()).hexdigest()[:12]
    spec = importlib.util.spec_from_file_location(mod_name, p)
    if spec is None or spec.loader is None:
        raise MissionFileError(f"{p}: cannot be imported as a Python module")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = mod
    try:
        spec.loader.exec_module(mod)
    except Exception as exc:  # noqa: BLE001 - the user's file: any failure is theirs to see
        sys.modules.pop(mod_name, None)
        raise MissionFileError(f"{p}: importing it failed: {type(exc).__name__}: {exc}") from exc
    run = getattr(mod, "run", None)
    if not inspect.iscoroutinefunction(run):
        raise MissionFileError(f"{p}: not a mission: it defines no `async def run(drone, ctx)`")
    try:
        inspect.signature(run).bind(None, None)
    except TypeError:
        raise MissionFileError(f"{p}: not a mission: run{inspect.signature(run)} cannot be called as run(drone, ctx)") from None
    defaults = getattr(mod, "DEFAULTS", None)
    if defaults is None:
        mod.DEFAULTS = {}
    elif not isinstance(defaults, dict) or not all(isinstance(k, str) for k in defaults):
        raise MissionFileError(f"{p}: DEFAULTS must be a dict of parameter names to values")
    checks = getattr(mod, "CHECKS", None)
    if checks is None:
        mod.CHECKS = DEFAULT_CHECKS
    else:
        from missions.common import Check

        if not isinstance(checks, (list, tuple)) or not all(isinstance(c, Check) for c in checks):
            raise MissionFileError(f"{p}: CHECKS must be a tuple of missions.common.Check")
    return mod
