"""Find a PX4 SITL build, read its version, choose the parameter set, check the ports.

Where PX4 is looked for, first hit wins:

1. an explicit path (``--px4 PATH`` / ``px4_path=``): the ``px4`` binary itself, a
   ``build/px4_sitl_default`` directory (with ``bin/px4`` and ``etc/``), a PX4-Autopilot source
   tree (its ``build/px4_sitl_default``), or an installed prefix with ``bin/px4`` and ``etc/``;
2. the ``PX4_SITL`` environment variable, with the same forms;
3. ``px4`` on ``PATH``.

The version is read from the build's ``src/lib/version/build_git_version.h``
(``PX4_GIT_TAG_STR``); where that header is absent (an installed package) the binary itself is
searched for its tag string. Parameter names move between releases, so the parameter set is
chosen by ``(major, minor)`` and an unknown version is a clear :class:`Px4VersionError`.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

PARAMS_DIR = Path(__file__).resolve().parent / "params"

PARAM_SETS: dict[tuple[int, int], str] = {(1, 15): "px4_v1_15.params"}
"""Known PX4 releases and the GPS-denied flow+range parameter file for each."""

SIM_PORT_BASE = 4560
"""simulator_mavlink connects to TCP 4560 + instance (the bridge listens)."""
OFFBOARD_PORT_BASE = 14540
"""MAVSDK / offboard API: PX4 sends to UDP 14540 + instance."""
OFFBOARD_LOCAL_PORT_BASE = 14580
"""PX4's own end of the offboard link: UDP 14580 + instance."""
GCS_PORT_BASE = 18570
"""PX4's ground-station link: UDP 18570 + instance."""
MAX_INSTANCE = OFFBOARD_LOCAL_PORT_BASE - OFFBOARD_PORT_BASE - 1
"""The highest instance id: 14540 + 39 < 14580, where PX4's own port block starts (every flight,
embedded or PX4, takes UDP 14540 + instance)."""
PX4_MAX_INSTANCE = 9
"""The highest PX4 SITL instance: PX4's ``px4-rc.mavlink`` sends every instance above 9 to the same
API port (14549), so two of them would answer one client."""


class Px4NotFound(FileNotFoundError):
    """No PX4 SITL binary where it was looked for; the message lists the places and how to point at one."""


class Px4VersionError(RuntimeError):
    """The PX4 version is unreadable or has no parameter set in the harness."""


class FoundBy(str, Enum):
    ARGUMENT = "argument"
    ENV = "PX4_SITL"
    PATH = "PATH"


@dataclass(frozen=True, order=True)
class Px4Version:
    """A PX4 release ``major.minor.patch`` (``tag`` keeps the raw string, e.g. ``v1.15.3-dirty``)."""

    major: int
    minor: int
    patch: int
    tag: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        for name in ("major", "minor", "patch"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise Px4VersionError(f"Px4Version.{name} must be an int >= 0, got {v!r}")

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"

    @classmethod
    def parse(cls, text: str) -> "Px4Version":
        """Parse ``v1.15.3``, ``1.15.3-dirty``, ``v1.16.0-rc1-12-gabc`` and the like."""
        m = re.search(r"v?(\d+)\.(\d+)\.(\d+)", text)
        if not m:
            raise Px4VersionError(f"cannot read a PX4 version from {text!r}")
        return cls(int(m[1]), int(m[2]), int(m[3]), text.strip())


@dataclass(frozen=True)
class Px4Install:
    """A PX4 SITL found on this machine.

    Attributes
    ----------
    binary : Path
        The ``px4`` executable.
    etc_dir : Path
        Its ROMFS (``etc/init.d-posix/rcS`` inside), passed to ``px4`` as the data path.
    version : Px4Version | None
        None when it could not be read.
    found_by : FoundBy
    """

    binary: Path
    etc_dir: Path
    version: Px4Version | None
    found_by: FoundBy

    def __post_init__(self) -> None:
        if not self.binary.is_file():
            raise Px4NotFound(f"PX4 binary {self.binary} is not a file")
        if not (self.etc_dir / "init.d-posix" / "rcS").is_file():
            raise Px4NotFound(f"{self.etc_dir} has no init.d-posix/rcS: not a PX4 SITL ROMFS")

    @property
    def build_dir(self) -> Path:
        return self.binary.parent.parent

    @property
    def airframes(self) -> list[str]:
        """Airframe names of this build (``10016_none_iris`` -> ``none_iris``)."""
        d = self.etc_dir / "init.d-posix" / "airframes"
        return sorted(re.sub(r"^\d+_", "", p.name) for p in d.iterdir() if re.match(r"^\d+_[^.]+$", p.name)) if d.is_dir() else []

    def params_file(self) -> Path:
        """The GPS-denied parameter file for this version (:class:`Px4VersionError` if none)."""
        return params_file_for(self.version)


def params_file_for(version: Px4Version | None) -> Path:
    """The repository's parameter file for ``version``; a clear error for an unknown release."""
    if version is None:
        raise Px4VersionError("PX4 version unknown: cannot choose a parameter set (names move between releases)")
    name = PARAM_SETS.get((version.major, version.minor))
    if name is None:
        known = ", ".join(f"{a}.{b}" for a, b in sorted(PARAM_SETS))
        raise Px4VersionError(
            f"PX4 {version} ({version.tag or 'no tag'}) has no parameter set in the harness (known: {known}); "
            f"parameter names move between releases, so the harness will not guess. Add harness/autopilots/px4/params/"
            f"px4_v{version.major}_{version.minor}.params after checking the names in src/modules/ekf2/module.yaml"
        )
    return PARAMS_DIR / name


def _layout(path: Path) -> tuple[Path, Path] | None:
    """(binary, etc_dir) for the forms a PX4 path may take, or None."""
    path = path.expanduser().resolve()
    cands: list[Path] = []
    if path.is_file():
        cands.append(path)
    else:
        cands += [path / "bin" / "px4", path / "build" / "px4_sitl_default" / "bin" / "px4", path / "px4"]
    for b in cands:
        if not b.is_file():
            continue
        for etc in (b.parent.parent / "etc", b.parent / "etc", b.parent.parent / "ROMFS" / "px4fmu_common"):
            if (etc / "init.d-posix" / "rcS").is_file():
                return b, etc
    return None


def read_version(binary: Path) -> Px4Version | None:
    """PX4's version from the build's git-version header, else from the binary's tag string."""
    header = binary.parent.parent / "src" / "lib" / "version" / "build_git_version.h"
    if header.is_file():
        m = re.search(r'PX4_GIT_TAG_STR\s+"([^"]+)"', header.read_text(errors="replace"))
        if m:
            try:
                return Px4Version.parse(m[1])
            except Px4VersionError:
                pass
    try:
        data = binary.read_bytes()
    except OSError:
        return None
    tags = re.findall(rb"\bv(\d+)\.(\d+)\.(\d+)(?:-[0-9A-Za-z.\-]+)?\x00", data)
    # the tag string sits beside the git hash in the version section; take the most frequent
    if not tags:
        return None
    best = max(set(tags), key=tags.count)
    return Px4Version(int(best[0]), int(best[1]), int(best[2]), "v" + ".".join(x.decode() for x in best))


def find_px4(px4_path: str | os.PathLike | None = None, *, env: dict | None = None) -> Px4Install:
    """Find PX4 SITL: ``px4_path``, then ``$PX4_SITL``, then ``px4`` on ``PATH``.

    Raises
    ------
    Px4NotFound
        With the places looked at and how to point at a build.
    """
    env = os.environ if env is None else env
    tried: list[str] = []
    attempts: list[tuple[FoundBy, Path]] = []
    if px4_path:
        attempts.append((FoundBy.ARGUMENT, Path(px4_path)))
    if env.get("PX4_SITL"):
        attempts.append((FoundBy.ENV, Path(env["PX4_SITL"])))
    on_path = shutil.which("px4", path=env.get("PATH"))
    if on_path:
        attempts.append((FoundBy.PATH, Path(on_path)))
    for how, p in attempts:
        lay = _layout(p)
        if lay is None:
            tried.append(f"{how.value}: {p} (no px4 binary with an etc/init.d-posix/rcS beside it)")
            if how is FoundBy.ARGUMENT:
                break  # an explicit path that is wrong is an error, not a reason to look elsewhere
            continue
        b, etc = lay
        return Px4Install(binary=b, etc_dir=etc, version=read_version(b), found_by=how)
    where = "; ".join(tried) if tried else "no --px4 PATH given, PX4_SITL unset, no px4 on PATH"
    raise Px4NotFound(
        f"PX4 SITL not found ({where}). Point at a build with --px4 PATH, the PX4_SITL environment "
        "variable, or put px4 on PATH (PATH may be the px4 binary, build/px4_sitl_default, or a "
        "PX4-Autopilot tree built with `make px4_sitl_default`)."
    )


def port_free(port: int, kind: int = socket.SOCK_STREAM, host: str = "127.0.0.1") -> bool:
    """True when ``port`` can be bound now (TCP by default, ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host if kind == socket.SOCK_STREAM else "0.0.0.0", port))
        except OSError:
            return False
    return True


def instance_ports(instance: int = 0) -> dict[str, tuple[int, str]]:
    """Ports one PX4 instance needs: name -> (port, 'tcp' | 'udp')."""
    if not (isinstance(instance, int) and 0 <= instance <= PX4_MAX_INSTANCE):
        raise ValueError(f"PX4 instance must be an int in 0..{PX4_MAX_INSTANCE}, got {instance!r}")
    return {
        "simulator": (SIM_PORT_BASE + instance, "tcp"),
        "offboard_api": (OFFBOARD_PORT_BASE + instance, "udp"),
        "offboard_local": (OFFBOARD_LOCAL_PORT_BASE + instance, "udp"),
        "gcs_local": (GCS_PORT_BASE + instance, "udp"),
    }


def check_ports(instance: int = 0) -> dict[str, dict]:
    """Whether each port of :func:`instance_ports` is free now."""
    out = {}
    for name, (port, proto) in instance_ports(instance).items():
        kind = socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM
        out[name] = {"port": port, "proto": proto, "free": port_free(port, kind)}
    return out


def px4_doctor(px4_path: str | os.PathLike | None = None, instance: int = 0) -> dict:
    """What ``uavsar px4 doctor`` reports: the PX4 found, its version, parameter set, ports.

    Returns a plain dict (JSON-ready): ``found`` (bool), ``binary``, ``etc_dir``, ``found_by``,
    ``version``, ``version_tag``, ``params_file`` (or ``params_error``), ``has_none_iris``,
    ``ports`` (name -> port, proto, free), ``ports_free`` (all free), ``lock_file`` (PX4's
    ``/tmp/px4_lock-<instance>`` exists: another PX4 of that instance may be running),
    ``error`` (why PX4 was not found), ``ok`` (found, known version, ports free).
    """
    rep: dict = {"found": False, "instance": instance}
    try:
        inst = find_px4(px4_path)
    except Px4NotFound as e:
        rep["error"] = str(e)
    else:
        rep.update(found=True, binary=str(inst.binary), etc_dir=str(inst.etc_dir), found_by=inst.found_by.value,
                   version=str(inst.version) if inst.version else None,
                   version_tag=inst.version.tag if inst.version else None,
                   has_none_iris="none_iris" in inst.airframes)
        try:
            rep["params_file"] = str(inst.params_file())
        except Px4VersionError as e:
            rep["params_error"] = str(e)
    rep["ports"] = check_ports(instance)
    rep["ports_free"] = all(p["free"] for p in rep["ports"].values())
    rep["lock_file"] = Path(f"/tmp/px4_lock-{instance}").exists()
    rep["ok"] = bool(rep["found"] and "params_file" in rep and rep["ports_free"])
    return rep
