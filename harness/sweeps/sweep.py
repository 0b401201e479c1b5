"""``uavsar sweep``: many flights over seeds, scenes and parameters, on a local pool or a Ray cluster.

A sweep file (YAML) names a mission, a backend and the parameters to vary; the cross product of
``vary`` (or an explicit ``runs`` list) becomes runs. Every run gets a stable id derived from its
parameters, its own process, its own autopilot instance (hence its own MAVLink/PX4 ports) and its
own directory ``DIR/runs/<id>/``. Results are one table (``results.csv``, ``results.json``), PNG
plots of each figure against each varied axis, and a summary with failure counts.

Execution
---------
* Local (default): a ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` context and
  ``workers`` processes. Each pool worker *supervises* one run at a time: it starts the flight as
  a child process (``python -m harness.sweeps.sweep _child RUN.json``) in a new session, with its logs in
  the run directory, waits under a per-run deadline (``time.monotonic``) and on expiry terminates,
  waits, then kills the child's process group. A flight that crashes or hangs is recorded as
  ``crashed`` / ``timed_out`` with its logs; the sweep goes on.
* Ray (``ray_address``): each run is a ``ray.remote(num_cpus=1)`` task running the same
  supervisor in a node-local temporary directory; its artefacts come back as a tar.gz and are
  unpacked into ``DIR/runs/<id>/`` by the driver.

Instances: a run takes the lowest free instance slot ``i`` on its host (an exclusive ``flock`` on
a per-user lock file, released by the kernel even on SIGKILL, and the ports 14540 + i (UDP) and
4560 + i (TCP) free to bind), so concurrent runs never share a port. ``i < 40`` keeps
``14540 + i`` clear of PX4's ``14580 + j`` ports.

Restart: a run is done when ``DIR/runs/<id>/report.json`` exists and parses (it is written
atomically: temporary file, fsync, ``os.replace``). A resumed sweep skips done runs; runs that
were in flight when the sweep was killed are flown again. Every start of a run appends one line
to ``DIR/runs/<id>/attempts.jsonl``.

Determinism: embedded flights run in lockstep (the vehicle clock moves only while the MAVSDK
mission waits, ``harness.flight.fly._Lockstep``), so a run flies the same flight on any executor and
every figure repeats exactly but ``wall_time_s``, ``realtime_factor`` and ``run_wall_s``
(``WALL_CLOCK_FIGURES``); :func:`compare_rows`. PX4 flights run on the wall clock and do not.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import fcntl
import hashlib
import io
import json
import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Iterable

from harness.flight.fly import Backend
from harness.outputs.jsonio import jsonable
from harness.world.sim import AidingMode

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# parameter names
# --------------------------------------------------------------------------------------------

EKF2_TO_EMBEDDED: dict[str, tuple[str, float]] = {
    # ekf2 name        (EkfParams field,              scale: field = scale * ekf2 value)
    "EKF2_OF_N_MIN": ("flow_noise_min_rad_s", 1.0),
    "EKF2_OF_N_MAX": ("flow_noise_max_rad_s", 1.0),
    "EKF2_OF_QMIN": ("flow_quality_min", 1.0),
    "EKF2_OF_DELAY": ("flow_time_offset_s", -1e-3),  # ms of delay -> seconds added to the stamp
    "EKF2_RNG_NOISE": ("range_noise_m", 1.0),
    "EKF2_RNG_SFE": ("range_noise_rel", 1.0),
    "EKF2_BARO_NOISE": ("baro_noise_m", 1.0),
    "EKF2_HEAD_NOISE": ("mag_heading_noise_rad", 1.0),
    "EKF2_GYR_NOISE": ("gyro_noise_rad_s_rt_hz", 1.0),
    "EKF2_ACC_NOISE": ("accel_noise_m_s2_rt_hz", 1.0),
    "EKF2_GYR_B_NOISE": ("gyro_bias_rw_rad_s2_rt_hz", 1.0),
    "EKF2_ACC_B_NOISE": ("accel_bias_rw_m_s3_rt_hz", 1.0),
}
"""ekf2 parameter names the embedded backend understands, mapped onto ``EkfParams`` fields.

``autopilot.EKF2_OF_N_MIN: 0.05`` sets ``EkfParams.flow_noise_min_rad_s = 0.05`` on the embedded
backend and the PX4 parameter ``EKF2_OF_N_MIN`` on PX4. ``EKF2_OF_DELAY`` is a delay in ms;
the embedded EKF's ``flow_time_offset_s`` is the (negative) shift of the stamp in seconds.
Gate parameters (``EKF2_*_GATE``, in sigmas) have no entry: the embedded EKF gates on a
chi-square probability; set ``autopilot.flow_gate_probability`` etc. directly.
"""

WALL_CLOCK_FIGURES: tuple[str, ...] = ("wall_time_s", "realtime_factor", "run_wall_s")
"""Figures that measure the wall clock, not the flight: never compared between sweeps."""

def compare_rows(a: dict, b: dict) -> list[str]:
    """Differences between two result rows of the same run id, e.g. the local and the Ray table.

    Embedded flights run in lockstep (``harness.flight.fly._Lockstep``): a seed flies the same flight
    every time, so every column must be equal (NaN equals NaN) but the wall-clock figures
    (``WALL_CLOCK_FIGURES``). PX4 flights are not repeatable this way (PX4 and its MAVSDK mission
    run on the wall clock); compare those by their spread, not with this.
    """
    bad = []
    for k in sorted(set(a) | set(b)):
        if k in WALL_CLOCK_FIGURES:
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, float) and isinstance(vb, float) and math.isnan(va) and math.isnan(vb):
            continue
        if va != vb:
            bad.append(f"{k}: {va!r} != {vb!r}")
    return bad


DEFAULT_FIGURES: tuple[str, ...] = (
    "sar.acceptance_rate",
    "sar.settled_acceptance_rate",
    "odometry.velocity_mae_m_s",
    "odometry.altitude_mae_m",
    "stability.horizontal_rms_m",
    "stability.max_tilt_deg",
)
"""Figures plotted against each varied axis when the sweep file names none."""

MAX_INSTANCES = 40
"""Instance slots per host (14540 + 39 < 14580, PX4's next port block)."""

_SEED_KEY, _SCENE_KEY = "seed", "scene"
_RUN_ID_SAFE = re.compile(r"[^A-Za-z0-9._=+-]")
_PX4_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


class SweepFileError(ValueError):
    """A sweep file is malformed; the message names the file and the entry."""


class SweepError(RuntimeError):
    """A sweep could not run (Ray missing, output directory unusable)."""


class Outcome(str, Enum):
    """How a run ended, as the supervisor saw it."""

    OK = "ok"  # the flight process exited normally and wrote its report (checks may fail)
    SETUP_FAILED = "setup_failed"  # FlightSetupError (no PX4, unknown mission, port taken)
    CRASHED = "crashed"  # the flight process died or exited with an error
    TIMED_OUT = "timed_out"  # the per-run deadline expired; the process group was killed


class ParamKind(str, Enum):
    SEED = "seed"
    SCENE = "scene"
    MISSION = "mission"
    AUTOPILOT = "autopilot"
    IMPAIRMENTS = "impairments"


# --------------------------------------------------------------------------------------------
# the sweep file model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One varied parameter: a namespaced ``key`` and its ``values`` (in file order)."""

    key: str
    values: tuple

    def __post_init__(self) -> None:
        if not self.values:
            raise ValueError(f"axis {self.key!r} has no values")


@dataclass(frozen=True)
class Band:
    """A shaded band on the plots of ``axis`` (e.g. the synthetic-array gate's speed window)."""

    axis: str
    low: float
    high: float
    label: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"band on {self.axis!r}: need finite low < high, got {self.low}, {self.high}")


@dataclass(frozen=True)
class RunSpec:
    """One run: its id, and every parameter that defines it (fixed and varied), sorted by key."""

    run_id: str
    params: tuple[tuple[str, Any], ...]

    def param(self, key: str, default: Any = None) -> Any:
        return dict(self.params).get(key, default)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file.

    Parameter keys: ``seed``, ``scene``, ``mission.<name>`` (a key of the mission's ``DEFAULTS``),
    ``autopilot.<name>`` (an ekf2 name of ``EKF2_TO_EMBEDDED`` or an ``EkfParams`` field on the
    embedded backend; any PX4 parameter name on PX4), ``impairments.front.<field>`` /
    ``impairments.down.<field>`` (``radar_emulator.adc.Impairments``).
    """

    name: str
    source: Path
    mission: str
    backend: Backend = Backend.EMBEDDED
    aiding: AidingMode = AidingMode.EMULATED
    px4_path: str | None = None
    fixed: tuple[tuple[str, Any], ...] = ()
    axes: tuple[Axis, ...] = ()
    run_list: tuple[tuple[tuple[str, Any], ...], ...] | None = None
    deadline_s: float = 900.0
    """Wall-clock limit of one run; then its process group is killed."""
    max_rtf: float = 4.0
    flight_log: bool = False
    images: int = 0
    figures: tuple[str, ...] = DEFAULT_FIGURES
    bands: tuple[Band, ...] = ()

    def __post_init__(self) -> None:
        if not (self.deadline_s > 0 and math.isfinite(self.deadline_s)):
            raise ValueError(f"deadline_s must be > 0, got {self.deadline_s}")
        if not self.max_rtf > 0:
            raise ValueError(f"max_rtf must be > 0, got {self.max_rtf}")

    @property
    def varied_keys(self) -> tuple[str, ...]:
        """Keys that take more than one value over the runs, in file order."""
        if self.run_list is None:
            return tuple(a.key for a in self.axes if len(a.values) > 1)
        keys: list[str] = []
        for entry in self.run_list:
            for k, _ in entry:
                if k not in keys:
                    keys.append(k)
        runs = self.runs()
        return tuple(k for k in keys if len({json.dumps(r.param(k)) for r in runs}) > 1)

    def runs(self) -> tuple[RunSpec, ...]:
        """Every run, in a stable order (the cross product in file order, or the list's order)."""
        import itertools

        if self.run_list is not None:
            combos = [dict(entry) for entry in self.run_list]
        else:
            combos = [dict(zip([a.key for a in self.axes], vals)) for vals in itertools.product(*[a.values for a in self.axes])]
        base = dict(self.fixed)
        runs = []
        for combo in combos:
            params = {**base, **combo}
            params.setdefault(_SEED_KEY, 0)
            params.setdefault(_SCENE_KEY, "lab")
            runs.append(RunSpec(self._run_id(params, combo), tuple(sorted(params.items()))))
        return tuple(runs)

    def _run_id(self, params: dict, varied: dict) -> str:
        """``<varied key tails>=<values>-<8 hex of sha1(everything that defines the flight)>``."""
        ident = {"mission": self.mission, "backend": self.backend.value, "aiding": self.aiding.value,
                 "max_rtf": self.max_rtf, "params": params}
        digest = hashlib.sha1(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:8]
        slug = "_".join(f"{k.rsplit('.', 1)[-1]}={_fmt(v)}" for k, v in varied.items())
        slug = _RUN_ID_SAFE.sub("-", slug)[:80] or "run"
        return f"{slug}-{digest}"


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def load_sweep(path: str | Path) -> SweepSpec:
    """Parse and validate a sweep file.

    Raises
    ------
    SweepFileError
        The file is missing, not YAML, or an entry is wrong; the message names the file and the
        entry (``acceptance.yaml: vary.mission.speed: 'speed' is not a parameter of lateral_pass``).
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise SweepFileError(f"{path}: cannot read the sweep file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise SweepFileError(f"{path}: not valid YAML: {exc}") from None
    return parse_sweep(data, source=path)


_TOP_KEYS = {"name", "mission", "backend", "aiding", "px4_path", "scene", "seeds", "fixed", "vary", "runs",
             "deadline_s", "max_rtf", "flight_log", "images", "figures", "bands"}


def parse_sweep(data: Any, *, source: str | Path = "<sweep>") -> SweepSpec:
    """Build a :class:`SweepSpec` from the YAML mapping ``data`` (see :func:`load_sweep`)."""
    import missions

    src = Path(source)

    def err(entry: str, what: str) -> SweepFileError:
        return SweepFileError(f"{src}: {entry}: {what}")

    if not isinstance(data, dict):
        raise SweepFileError(f"{src}: the sweep file must be a mapping, got {type(data).__name__}")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise err(unknown[0], f"unknown entry; known: {', '.join(sorted(_TOP_KEYS))}")
    if "mission" not in data:
        raise err("mission", f"missing; one of {', '.join(missions.MISSIONS)}")
    mission = data["mission"]
    try:
        mission_mod = missions.load(str(mission))
    except ValueError as exc:
        raise err("mission", str(exc)) from None
    backend = _enum(Backend, data.get("backend", "embedded"), err("backend", ""))
    aiding = _enum(AidingMode, data.get("aiding", "emulated"), err("aiding", ""))
    mission_keys = set(getattr(mission_mod, "DEFAULTS", {}))

    def check_param(entry: str, key: Any, value: Any) -> tuple[str, Any]:
        if not isinstance(key, str):
            raise err(entry, f"parameter names are strings, got {key!r}")
        return key, _validate_param(key, value, backend, str(mission), mission_keys, lambda w: err(f"{entry}", w))

    fixed: dict[str, Any] = {}
    if "scene" in data:
        fixed[_SCENE_KEY] = check_param("scene", _SCENE_KEY, data["scene"])[1]
    raw_fixed = data.get("fixed", {}) or {}
    if not isinstance(raw_fixed, dict):
        raise err("fixed", f"must be a mapping of parameter: value, got {type(raw_fixed).__name__}")
    for k, v in raw_fixed.items():
        fixed[k] = check_param(f"fixed.{k}", k, v)[1]

    axes: list[Axis] = []
    raw_vary = data.get("vary", {}) or {}
    if not isinstance(raw_vary, dict):
        raise err("vary", f"must be a mapping of parameter: [values], got {type(raw_vary).__name__}")
    for k, vals in raw_vary.items():
        vals = _as_list(vals, err(f"vary.{k}", ""))
        if not vals:
            raise err(f"vary.{k}", "no values")
        if k in fixed:
            raise err(f"vary.{k}", "is also fixed")
        if k == _SEED_KEY and "seeds" in data:
            raise err(f"vary.{k}", "seeds are given twice (top-level 'seeds' and 'vary.seed')")
        axes.append(Axis(k, tuple(check_param(f"vary.{k}", k, v)[1] for v in vals)))
        if len(set(json.dumps(v) for v in axes[-1].values)) != len(vals):
            raise err(f"vary.{k}", "repeats a value")

    if "seeds" in data:  # seeds vary fastest: the last axis of the cross product
        seeds = data["seeds"]
        if isinstance(seeds, int) and not isinstance(seeds, bool):
            seeds = list(range(seeds))
        axes.append(Axis(_SEED_KEY, tuple(check_param("seeds", _SEED_KEY, s)[1] for s in _as_list(seeds, err("seeds", "")))))

    run_list = None
    if "runs" in data:
        if raw_vary:
            raise err("runs", "give either 'vary' (a cross product) or 'runs' (a list), not both")
        raw_runs = data["runs"]
        if not isinstance(raw_runs, list) or not raw_runs:
            raise err("runs", "must be a non-empty list of {parameter: value} mappings")
        seed_axis = axes.pop() if axes else None
        entries = []
        for i, entry in enumerate(raw_runs):
            if not isinstance(entry, dict):
                raise err(f"runs[{i}]", f"must be a mapping of parameter: value, got {type(entry).__name__}")
            checked = dict(check_param(f"runs[{i}].{k}", k, v) for k, v in entry.items())
            for s in (seed_axis.values if seed_axis and _SEED_KEY not in checked else (None,)):
                e = dict(checked)
                if s is not None:
                    e[_SEED_KEY] = s
                entries.append(tuple(e.items()))
        run_list = tuple(entries)

    figures = data.get("figures", list(DEFAULT_FIGURES))
    if not isinstance(figures, list) or not all(isinstance(f, str) for f in figures):
        raise err("figures", "must be a list of dotted report figures (sar.acceptance_rate, ...)")
    bands = []
    for i, b in enumerate(_as_list(data.get("bands", []), err("bands", ""))):
        if not isinstance(b, dict) or not {"axis", "low", "high"} <= set(b):
            raise err(f"bands[{i}]", "needs axis, low, high (and optionally label)")
        try:
            bands.append(Band(str(b["axis"]), float(b["low"]), float(b["high"]), str(b.get("label", ""))))
        except (TypeError, ValueError) as exc:
            raise err(f"bands[{i}]", str(exc)) from None

    try:
        spec = SweepSpec(
            name=str(data.get("name", src.stem)), source=src, mission=str(mission), backend=backend, aiding=aiding,
            px4_path=data.get("px4_path"), fixed=tuple(fixed.items()), axes=tuple(axes), run_list=run_list,
            deadline_s=float(data.get("deadline_s", 900.0)), max_rtf=float(data.get("max_rtf", 4.0)),
            flight_log=bool(data.get("flight_log", False)), images=int(data.get("images", 0)),
            figures=tuple(figures), bands=tuple(bands),
        )
    except (TypeError, ValueError) as exc:
        raise SweepFileError(f"{src}: {exc}") from None
    runs = spec.runs()
    seen: dict[str, int] = {}
    for i, r in enumerate(runs):
        if r.run_id in seen:
            raise SweepFileError(f"{src}: runs {seen[r.run_id]} and {i} have the same parameters ({r.run_id})")
        seen[r.run_id] = i
        try:  # every run's autopilot and emulator settings construct
            _fly_overrides(spec, r)
        except (TypeError, ValueError) as exc:
            raise SweepFileError(f"{src}: run {r.run_id}: {exc}") from None
    return spec


def _enum(cls, value: Any, e: SweepFileError):
    try:
        return cls(value)
    except ValueError:
        raise SweepFileError(f"{e.args[0]}{value!r} is not one of {', '.join(m.value for m in cls)}") from None


def _as_list(v: Any, e: SweepFileError) -> list:
    if isinstance(v, (list, tuple)):
        return list(v)
    raise SweepFileError(f"{e.args[0]}must be a list, got {v!r}")


def _validate_param(key: str, value: Any, backend: Backend, mission: str, mission_keys: set, err) -> Any:
    """The checked value of parameter ``key``; ``err(what)`` makes the error."""
    from radar_emulator.adc import Impairments

    kind, _, name = key.partition(".")
    try:
        kind_e = ParamKind(kind)
    except ValueError:
        raise err(f"{key!r} is not a parameter; use seed, scene, mission.<name>, autopilot.<name>, "
                  "impairments.front.<field> or impairments.down.<field>") from None
    if isinstance(value, (dict, list)):
        raise err(f"{key}: a value must be a scalar, got {value!r}")
    if kind_e is ParamKind.SEED:
        if name or isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise err(f"seed must be an integer >= 0, got {value!r}")
        return value
    if kind_e is ParamKind.SCENE:
        from radar_emulator.scene import available_scenes

        if name or not isinstance(value, str):
            raise err(f"scene must be a scene name or YAML path, got {value!r}")
        if value not in available_scenes() and not Path(value).is_file():
            raise err(f"unknown scene {value!r}; packaged: {', '.join(available_scenes())}")
        return value
    if not name:
        raise err(f"{key!r} needs a name after '{kind}.'")
    if kind_e is ParamKind.MISSION:
        if name not in mission_keys:
            raise err(f"{name!r} is not a parameter of {mission}; known: {', '.join(sorted(mission_keys))}")
        return value
    if kind_e is ParamKind.AUTOPILOT:
        from harness.autopilots.embedded.ekf import EkfParams

        if backend is Backend.PX4:
            if not _PX4_NAME.match(name):
                raise err(f"{name!r} is not a PX4 parameter name")
        else:
            fields = {f.name for f in dataclasses.fields(EkfParams)}
            if name not in EKF2_TO_EMBEDDED and name not in fields:
                raise err(f"{name!r} is not known to the embedded autopilot; ekf2 names: "
                          f"{', '.join(EKF2_TO_EMBEDDED)}; or an EkfParams field")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise err(f"{key} must be a number, got {value!r}")
        return value
    radar, _, fld = name.partition(".")
    if radar not in ("front", "down") or not fld:
        raise err(f"{key!r}: use impairments.front.<field> or impairments.down.<field>")
    fields = {f.name for f in dataclasses.fields(Impairments)}
    if fld not in fields:
        raise err(f"{fld!r} is not an emulator impairment; known: {', '.join(sorted(fields))}")
    return value


def _fly_overrides(spec: SweepSpec, run: RunSpec) -> dict:
    """FlyConfig keyword arguments (besides out, instance, progress) for ``run``.

    Raises ValueError (from EkfParams / Impairments validation) when a value is out of range.
    """
    from radar_emulator.adc import Impairments

    p = dict(run.params)
    mission_params = {k.split(".", 1)[1]: v for k, v in p.items() if k.startswith("mission.")}
    auto = {k.split(".", 1)[1]: v for k, v in p.items() if k.startswith("autopilot.")}
    imp: dict[str, dict] = {"front": {}, "down": {}}
    for k, v in p.items():
        if k.startswith("impairments."):
            _, radar, fld = k.split(".", 2)
            imp[radar][fld] = v
    kw: dict[str, Any] = dict(mission=spec.mission, backend=spec.backend, px4_path=spec.px4_path, scene=p[_SCENE_KEY],
                              seed=p[_SEED_KEY], mission_params=mission_params, aiding=spec.aiding, max_rtf=spec.max_rtf,
                              log=spec.flight_log, images=spec.images, deadline_s=0.9 * spec.deadline_s)
    if spec.backend is Backend.PX4:
        kw["px4_params"] = tuple(sorted(auto.items()))
    else:
        from harness.autopilots.embedded.ekf import EkfParams

        ekf: dict[str, Any] = {}
        for name, v in auto.items():
            fld, scale = EKF2_TO_EMBEDDED.get(name, (name, 1.0))
            default = getattr(EkfParams(), fld)
            ekf[fld] = type(default)(scale * v) if isinstance(default, (int, float)) else v
        EkfParams(**ekf)  # validates
        kw["ekf_overrides"] = tuple(sorted(ekf.items()))
    for radar in ("front", "down"):
        if imp[radar]:
            kw[f"{radar}_impairments"] = Impairments(**imp[radar])
    return kw


# --------------------------------------------------------------------------------------------
# one run: the supervisor and the flight child
# --------------------------------------------------------------------------------------------


def _atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see the old file or the whole new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


@contextlib.contextmanager
def instance_slot(max_instances: int = MAX_INSTANCES):
    """Hold the lowest free instance slot on this host for the duration of the block.

    A slot is an exclusive ``flock`` on ``$TMPDIR/uavsar-instances-<uid>/<i>.lock`` (the kernel
    drops it when the holder dies, even on SIGKILL) with UDP 14540 + i and TCP 4560 + i free.
    """
    root = Path(tempfile.gettempdir()) / f"uavsar-instances-{os.getuid()}"
    root.mkdir(exist_ok=True)
    deadline = time.monotonic() + 600.0
    while True:
        for i in range(max_instances):
            f = open(root / f"{i}.lock", "w")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            if _port_free(14540 + i, socket.SOCK_DGRAM) and _port_free(4560 + i, socket.SOCK_STREAM):
                try:
                    yield i
                finally:
                    fcntl.flock(f, fcntl.LOCK_UN)
                    f.close()
                return
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        if time.monotonic() > deadline:
            raise SweepError(f"no free instance slot among {max_instances} on {socket.gethostname()}")
        time.sleep(0.5)


def _tail(path: Path, n: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def _kill_group(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Terminate the child's process group, wait ``grace_s``, then kill it."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def execute_run(payload: dict, work_dir: str, pack: bool = False) -> dict:
    """Fly one run in a child process under a deadline; return its record.

    Parameters
    ----------
    payload : dict
        ``{"run_id", "params", "fly": FlyConfig keywords (JSON-able), "deadline_s"}``.
    work_dir : str
        The run directory: ``run.json``, ``attempts.jsonl``, ``stdout.log``, ``stderr.log`` and the
        flight's own outputs in ``flight/``.
    pack : bool
        Return the run directory as a tar.gz in ``record["_artefacts"]`` (Ray: the driver unpacks it).

    Returns
    -------
    dict
        ``{"run_id", "params", "outcome", "returncode", "run_wall_s", "instance", "host",
        "logs", "error", "report"}``; ``report`` is the flight's report (None unless ``ok``).
    """
    wd = Path(work_dir)
    wd.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with instance_slot() as instance:
        run_json = wd / "run.json"
        _atomic_write_text(run_json, json.dumps({**payload, "instance": instance}, indent=2))
        with open(wd / "attempts.jsonl", "a") as f:
            f.write(json.dumps({"started_unix_s": time.time(), "host": socket.gethostname(), "pid": os.getpid(),
                                "instance": instance}) + "\n")
        with open(wd / "stdout.log", "wb") as out, open(wd / "stderr.log", "wb") as err:
            env = {**os.environ, "PYTHONUNBUFFERED": "1"}
            proc = subprocess.Popen([sys.executable, "-m", "harness.sweeps.sweep", "_child", str(run_json)], stdout=out,
                                    stderr=err, stdin=subprocess.DEVNULL, cwd=str(wd), env=env, start_new_session=True)
            timed_out = False
            try:
                proc.wait(timeout=float(payload["deadline_s"]))
            except subprocess.TimeoutExpired:
                timed_out = True
                log.warning("run %s: past its %.0f s deadline; killing it", payload["run_id"], payload["deadline_s"])
            finally:
                _kill_group(proc)  # also reaps anything the flight left behind in its group
    rc = proc.returncode
    report = None
    error = ""
    if timed_out:
        outcome = Outcome.TIMED_OUT
        error = f"killed after the {payload['deadline_s']:.0f} s deadline"
    elif rc == 0:
        try:
            report = json.loads((wd / "flight" / "report.json").read_text())
            outcome = Outcome.OK
        except (OSError, ValueError) as exc:
            outcome, error = Outcome.CRASHED, f"exited 0 without a readable flight/report.json: {exc}"
    elif rc == 2:
        outcome, error = Outcome.SETUP_FAILED, _tail(wd / "stderr.log", 5)
    else:
        outcome = Outcome.CRASHED
        error = f"exit status {rc}" + (f" (signal {-rc})" if rc is not None and rc < 0 else "")
    record = {
        "run_id": payload["run_id"], "params": payload["params"], "outcome": outcome.value, "returncode": rc,
        "run_wall_s": time.monotonic() - t0, "instance": instance, "host": socket.gethostname(),
        "logs": {"stdout": "stdout.log", "stderr": "stderr.log"}, "error": error,
        "stderr_tail": _tail(wd / "stderr.log") if outcome is not Outcome.OK else "", "report": report,
    }
    if pack:
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            tar.add(wd, arcname=".")
        record["_artefacts"] = buf.getvalue()
    return record


def _watch_parent(parent_pid: int, period_s: float = 0.5, group: bool = False) -> None:
    """Exit (killing our process group if ``group``) as soon as ``parent_pid`` is gone."""

    def watch() -> None:
        while True:
            time.sleep(period_s)
            if os.getppid() != parent_pid:
                if group:
                    with contextlib.suppress(OSError):
                        os.killpg(os.getpgrp(), signal.SIGKILL)
                os._exit(70)

    threading.Thread(target=watch, name="uavsar-parent-watch", daemon=True).start()


def _child_main(run_json: str) -> int:
    """Entry point of the flight process: build the FlyConfig from ``run.json`` and fly."""
    from radar_emulator.adc import Impairments

    from harness.flight.fly import FlightSetupError, FlyConfig, fly

    _watch_parent(os.getppid(), group=True)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    payload = json.loads(Path(run_json).read_text())
    kw = dict(payload["fly"])
    kw["backend"] = Backend(kw["backend"])
    kw["aiding"] = AidingMode(kw["aiding"])
    for radar in ("front", "down"):
        if kw.get(f"{radar}_impairments") is not None:
            kw[f"{radar}_impairments"] = Impairments(**kw[f"{radar}_impairments"])
    for k in ("ekf_overrides", "px4_params"):
        if k in kw:
            kw[k] = tuple(tuple(x) for x in kw[k])
    cfg = FlyConfig(**kw, out=Path(run_json).parent / "flight", instance=int(payload["instance"]), progress=False)
    try:
        report = fly(cfg)
    except FlightSetupError as exc:
        log.error("setup failed: %s", exc)
        print(f"setup failed: {exc}", file=sys.stderr)
        return 2
    log.info("run %s: %s, passed=%s", payload["run_id"], report.get("status"), report.get("passed"))
    return 0


def _payload(spec: SweepSpec, run: RunSpec) -> dict:
    kw = _fly_overrides(spec, run)
    kw["backend"] = kw["backend"].value
    kw["aiding"] = kw["aiding"].value
    for radar in ("front", "down"):
        if f"{radar}_impairments" in kw:
            kw[f"{radar}_impairments"] = dataclasses.asdict(kw[f"{radar}_impairments"])
    return {"run_id": run.run_id, "params": dict(run.params), "fly": kw, "deadline_s": spec.deadline_s}


def _worker_init(parent_pid: int) -> None:
    _watch_parent(parent_pid)


def _ray_execute(payload: dict) -> dict:
    """The Ray task body: supervise the run in a node-local temporary directory, pack it."""
    with tempfile.TemporaryDirectory(prefix=f"uavsar-sweep-{payload['run_id'][:40]}-") as tmp:
        return execute_run(payload, tmp, pack=True)


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------


def run_is_done(run_dir: Path) -> bool:
    """A run is done when ``run_dir/report.json`` parses and carries its outcome."""
    try:
        rec = json.loads((run_dir / "report.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(rec, dict) and "outcome" in rec and "run_id" in rec


def figures_of(report: dict | None) -> dict[str, float]:
    """The report's scalar figures as ``{dotted.name: value}`` (numbers and booleans)."""
    out: dict[str, float] = {}
    if not report:
        return out
    for k in ("sim_time_s", "wall_time_s", "realtime_factor"):
        if isinstance(report.get(k), (int, float)):
            out[k] = report[k]

    def walk(prefix: str, d: dict) -> None:
        for k, v in d.items():
            if isinstance(v, bool):
                out[f"{prefix}{k}"] = int(v)
            elif isinstance(v, (int, float)):
                out[f"{prefix}{k}"] = v
            elif isinstance(v, dict) and k != "timeline":
                walk(f"{prefix}{k}.", v)

    for section in ("stability", "odometry", "sar", "imaging"):
        if isinstance(report.get(section), dict):
            walk(f"{section}.", report[section])
    return out


def row_of(record: dict) -> dict:
    """One table row: id, outcome, status, verdict, parameters, figures, check verdicts."""
    rep = record.get("report") or {}
    row: dict[str, Any] = {"run_id": record["run_id"], "outcome": record["outcome"],
                           "status": rep.get("status", record.get("error", "")),
                           "passed": bool(rep.get("passed", False)) and record["outcome"] == Outcome.OK.value,
                           "run_wall_s": record.get("run_wall_s")}
    for k, v in sorted(record["params"].items()):
        row[f"param.{k}"] = v
    row.update(figures_of(rep))
    for c in rep.get("checks", []):
        row[f"check.{c['name']}"] = bool(c["passed"])
    return row


def _summary(spec: SweepSpec, rows: list[dict]) -> dict:
    by_outcome = {o.value: sum(r["outcome"] == o.value for r in rows) for o in Outcome}
    failed_checks: dict[str, int] = {}
    for r in rows:
        for k, v in r.items():
            if k.startswith("check.") and v is False:
                failed_checks[k[6:]] = failed_checks.get(k[6:], 0) + 1
    per_axis: dict[str, dict[str, dict[str, int]]] = {}
    for key in spec.varied_keys:
        d: dict[str, dict[str, int]] = {}
        for r in rows:
            v = _fmt(r.get(f"param.{key}"))
            e = d.setdefault(v, {"runs": 0, "failed": 0})
            e["runs"] += 1
            e["failed"] += int(not r["passed"])
        per_axis[key] = d
    return {"sweep": spec.name, "runs": len(rows), "passed": sum(r["passed"] for r in rows),
            "failed": sum(not r["passed"] for r in rows), "outcomes": by_outcome,
            "failed_checks": dict(sorted(failed_checks.items(), key=lambda kv: -kv[1])), "failed_by_axis": per_axis}


def write_results(spec: SweepSpec, out: Path, runs: Iterable[RunSpec]) -> dict:
    """Collect every done run's record into ``results.csv``, ``results.json``, plots and a summary."""
    records = []
    for run in runs:
        p = out / "runs" / run.run_id / "report.json"
        if run_is_done(p.parent):
            records.append(json.loads(p.read_text()))
    rows = [row_of(r) for r in records]
    head = ["run_id", "outcome", "status", "passed", "run_wall_s"]
    params = sorted({k for r in rows for k in r if k.startswith("param.")})
    checks = sorted({k for r in rows for k in r if k.startswith("check.")})
    figs = sorted({k for r in rows for k in r} - set(head) - set(params) - set(checks))
    columns = head + params + figs + checks
    with open(out / "results.csv.tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    os.replace(out / "results.csv.tmp", out / "results.csv")
    summary = _summary(spec, rows)
    plots = plot_results(spec, rows, out / "plots")
    summary["plots"] = [str(p.relative_to(out)) for p in plots]
    _atomic_write_text(out / "results.json", json.dumps(jsonable({"sweep": spec.name, "columns": columns, "rows": rows,
                                                                     "summary": summary}), indent=2))
    _atomic_write_text(out / "summary.json", json.dumps(jsonable(summary), indent=2))
    return {"rows": rows, "columns": columns, "summary": summary, "plots": plots}


def _bands_for(spec: SweepSpec, key: str) -> list[Band]:
    bands = [b for b in spec.bands if b.axis == key]
    if not bands and key == "mission.speed_m_s":
        from uavsar.sar.gate import GatePreset

        gate = GatePreset.PAPER.value
        bands = [Band(key, gate.vy_min_m_s, gate.vy_max_m_s, "synthetic-array gate |v_y| window")]
    return bands


def plot_results(spec: SweepSpec, rows: list[dict], plot_dir: Path) -> list[Path]:
    """One PNG per (figure, varied axis): every run as a dot (failed runs as red crosses), the
    mean over the other axes as a line, and the sweep's bands shaded."""
    from harness.outputs.plots import plt, save_figure

    plot_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    keys = spec.varied_keys or ((_SEED_KEY,) if rows else ())
    for key in keys:
        xs_raw = [r.get(f"param.{key}") for r in rows]
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs_raw)
        cats = sorted({str(x) for x in xs_raw}) if not numeric else []
        for fig_name in spec.figures:
            pts = [(x if numeric else cats.index(str(x)), r.get(fig_name), r["passed"]) for x, r in zip(xs_raw, rows)
                   if isinstance(r.get(fig_name), (int, float)) and math.isfinite(r[fig_name])]
            fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
            for b in _bands_for(spec, key):
                ax.axvspan(b.low, b.high, color="tab:green", alpha=0.15, label=b.label or f"{b.low:g}-{b.high:g}")
            if pts:
                ok = [(x, y) for x, y, p in pts if p]
                bad = [(x, y) for x, y, p in pts if not p]
                if ok:
                    ax.plot(*zip(*ok), "o", color="tab:blue", alpha=0.7, label="run (passed)")
                if bad:
                    ax.plot(*zip(*bad), "x", color="tab:red", label="run (failed)")
                groups: dict[float, list[float]] = {}
                for x, y, _ in pts:
                    groups.setdefault(x, []).append(y)
                gx = sorted(groups)
                ax.plot(gx, [sum(groups[x]) / len(groups[x]) for x in gx], "-", color="black", lw=1.2, label="mean")
            else:
                ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center")
            if cats:
                ax.set_xticks(range(len(cats)), cats, rotation=20)
            ax.set_xlabel(key)
            ax.set_ylabel(fig_name)
            ax.set_title(f"{spec.name}: {fig_name} vs {key}", fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
            paths.append(save_figure(fig, plot_dir / f"{_RUN_ID_SAFE.sub('-', fig_name)}__vs__{_RUN_ID_SAFE.sub('-', key)}.png"))
    return paths


# --------------------------------------------------------------------------------------------
# the sweep
# --------------------------------------------------------------------------------------------


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("[red]failures {task.fields[failures]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    disable=not enabled, console=Console(stderr=True))


def _store(out: Path, record: dict) -> bool:
    """Write a finished run's record (unpacking Ray artefacts first); return whether it failed."""
    run_dir = out / "runs" / record["run_id"]
    run_dir.mkdir(parents=True, exist_ok=True)
    blob = record.pop("_artefacts", None)
    if blob is not None:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
            tar.extractall(run_dir, filter="data")
    _atomic_write_text(run_dir / "report.json", json.dumps(jsonable(record), indent=2))
    return not (record["outcome"] == Outcome.OK.value and (record.get("report") or {}).get("passed", False))


def _failed_record(payload: dict, exc: BaseException) -> dict:
    return {"run_id": payload["run_id"], "params": payload["params"], "outcome": Outcome.CRASHED.value,
            "returncode": None, "run_wall_s": None, "instance": None, "host": socket.gethostname(),
            "logs": {}, "error": f"supervisor failed: {type(exc).__name__}: {exc}", "stderr_tail": "", "report": None}


def run_sweep(path: str | Path, workers: int = 2, ray_address: str | None = None, out: str | Path | None = None,
              progress: bool = True, retry_failed: bool = False) -> dict:
    """Run (or resume) the sweep in ``path``; write its table, plots and summary into ``out``.

    Parameters
    ----------
    path : path of the sweep YAML.
    workers : concurrent runs on the local pool (also Ray's CPU count when it starts a local Ray).
    ray_address : None for the local pool; ``"local"`` starts (or reuses) a local Ray with
        ``num_cpus=workers``; ``"auto"`` or ``"HOST:PORT"`` / ``"ray://..."`` joins a cluster.
    out : output directory (default ``runs/sweeps/<sweep name>``).
    progress : show a progress bar on stderr.
    retry_failed : fly again the runs recorded as crashed / timed out / setup failed.

    Returns
    -------
    dict
        ``{"out", "results_csv", "results_json", "plots", "summary", "rows", "skipped", "flown"}``.
    """
    spec = load_sweep(path)
    if workers < 1:
        raise SweepError(f"workers must be >= 1, got {workers}")
    out_dir = Path(out) if out is not None else Path("runs") / "sweeps" / spec.name
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "sweep.yaml").write_text(Path(path).read_text())
    runs = spec.runs()
    todo = []
    for r in runs:
        d = out_dir / "runs" / r.run_id
        if run_is_done(d):
            if not retry_failed or json.loads((d / "report.json").read_text())["outcome"] == Outcome.OK.value:
                continue
            (d / "report.json").unlink()
        todo.append(r)
    skipped = len(runs) - len(todo)
    failures = sum(1 for r in runs if r not in todo and _record_failed(out_dir / "runs" / r.run_id))
    log.info("sweep %s: %d runs, %d already done, %d to fly", spec.name, len(runs), skipped, len(todo))
    payloads = [_payload(spec, r) for r in todo]
    with _progress(progress) as prog:
        task = prog.add_task(spec.name, total=len(runs), completed=skipped, failures=failures)

        def done(record: dict) -> None:
            nonlocal failures
            failures += _store(out_dir, record)
            prog.update(task, advance=1, failures=failures)

        if ray_address is None:
            _run_local(payloads, out_dir, workers, done)
        else:
            _run_ray(payloads, ray_address, workers, done)
    res = write_results(spec, out_dir, runs)
    return {"out": str(out_dir), "results_csv": str(out_dir / "results.csv"), "results_json": str(out_dir / "results.json"),
            "plots": [str(p) for p in res["plots"]], "summary": res["summary"], "rows": res["rows"],
            "skipped": skipped, "flown": len(todo)}


def _record_failed(run_dir: Path) -> bool:
    rec = json.loads((run_dir / "report.json").read_text())
    return not (rec["outcome"] == Outcome.OK.value and (rec.get("report") or {}).get("passed", False))


def _run_local(payloads: list[dict], out: Path, workers: int, done) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if not payloads:
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(payloads)), mp_context=ctx, initializer=_worker_init,
                             initargs=(os.getpid(),)) as pool:
        futs = {pool.submit(execute_run, p, str(out / "runs" / p["run_id"])): p for p in payloads}
        for fut in as_completed(futs):
            try:
                rec = fut.result()
            except Exception as exc:  # the supervisor itself failed: record it, keep going
                log.error("run %s: %s", futs[fut]["run_id"], exc)
                rec = _failed_record(futs[fut], exc)
            done(rec)


def _run_ray(payloads: list[dict], address: str, workers: int, done) -> None:
    try:
        import ray
    except ImportError as exc:
        raise SweepError(f"--ray needs the 'ray' package (pip install ray): {exc}") from None
    if not ray.is_initialized():
        try:
            if address == "local":
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise SweepError(f"cannot reach the Ray cluster at {address!r}: {exc} "
                             "(use 'local' to start one on this machine)") from None
    if not payloads:
        return
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
    pending = {task.remote(p): p for p in payloads}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            p = pending.pop(ref)
            try:
                rec = ray.get(ref)
            except Exception as exc:  # the task or its node failed
                log.error("run %s: %s", p["run_id"], exc)
                rec = _failed_record(p, exc)
            done(rec)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "_child":
        sys.exit(_child_main(sys.argv[2]))
    print("usage: python -m harness.sweeps.sweep _child RUN.json (internal); use `uavsar sweep SWEEP.yaml`", file=sys.stderr)
    sys.exit(64)
