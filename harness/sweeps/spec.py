"""``uavsar sweep``: many flights over seeds, scenes and parameters, on a local pool or a Ray cluster.

A sweep file (YAML) names a mission, a backend and the parameters to vary; the cross product of
``vary`` (or an explicit ``runs`` list) becomes runs. Every run gets a stable id derived from its
parameters, its own process, its own autopilot instance (hence its own MAVLink/PX4 ports) and its
own directory ``DIR/runs/<id>/``. Results are one table (``results.csv``, ``results.json``), PNG
plots of each figure against each varied axis, and a summary with failure counts.

This module: the sweep file, its validation, and one run's flight configuration
(:func:`fly_overrides`). Execution is in :mod:`harness.sweeps.execute`, the table in
:mod:`harness.sweeps.table`, the plots in :mod:`harness.sweeps.plots`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from harness.flight.fly import Backend
from harness.world.sim import AidingMode
from uavsar.measurements import RadarAiding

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


DEFAULT_FIGURES: tuple[str, ...] = (
    "sar.acceptance_rate",
    "sar.settled_acceptance_rate",
    "odometry.velocity_mae_m_s",
    "odometry.altitude_mae_m",
    "stability.horizontal_rms_m",
    "stability.max_tilt_deg",
)
"""Figures plotted against each varied axis when the sweep file names none."""

SEED_KEY, SCENE_KEY = "seed", "scene"
RUN_ID_SAFE = re.compile(r"[^A-Za-z0-9._=+-]")
SWEEP_NAME = re.compile(r"^[A-Za-z0-9._=+-]{1,128}$")
"""A sweep's ``name``: one plain folder name (it becomes ``runs/sweeps/<name>``)."""
_PX4_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


MAX_RUNS = 10_000
"""Most runs one sweep file may define (the cross product of ``vary`` and ``seeds``, or ``runs``):
at a minute or more a flight, 10,000 runs are a week of one machine. Counted before any run is
built, so ``seeds: 1000000000`` is refused at once rather than filling memory."""

MAX_SWEEP_FILE_BYTES = 1 * 2**20
"""Largest sweep YAML read [bytes] (1 MiB); the example sweeps are under 2 KiB."""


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
    radar_aiding: RadarAiding = RadarAiding.FLOW
    """How the front radar's velocity reaches the EKF (``uavsar fly --radar-aiding``; embedded only)."""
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
            params.setdefault(SEED_KEY, 0)
            params.setdefault(SCENE_KEY, "lab")
            runs.append(RunSpec(self._run_id(params, combo), tuple(sorted(params.items()))))
        return tuple(runs)

    def _run_id(self, params: dict, varied: dict) -> str:
        """``<varied key tails>=<values>-<8 hex of sha1(everything that defines the flight)>``."""
        ident = {"mission": self.mission, "backend": self.backend.value, "aiding": self.aiding.value,
                 "max_rtf": self.max_rtf, "params": params}
        if self.radar_aiding is not RadarAiding.FLOW:  # flow: the run ids of earlier sweeps stay as they were
            ident["radar_aiding"] = self.radar_aiding.value
        digest = hashlib.sha1(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:8]
        slug = "_".join(f"{k.rsplit('.', 1)[-1]}={fmt_value(v)}" for k, v in varied.items())
        slug = RUN_ID_SAFE.sub("-", slug)[:80] or "run"
        return f"{slug}-{digest}"


def fmt_value(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def load_sweep(path: str | Path) -> SweepSpec:
    """Parse and validate a sweep file.

    Raises
    ------
    SweepFileError
        The file is missing, not YAML, or an entry is wrong; the message names the file and the
        entry (``acceptance.yaml: vary.mission.speed: 'speed' is not a parameter of lateral_pass``).
    """
    from radar_emulator.yamlfile import load_yaml_file

    path = Path(path)
    data = load_yaml_file(path, MAX_SWEEP_FILE_BYTES, SweepFileError, str(path), "MAX_SWEEP_FILE_BYTES")
    return parse_sweep(data, source=path)


_TOP_KEYS = {"name", "mission", "backend", "aiding", "radar_aiding", "px4_path", "scene", "seeds", "fixed", "vary", "runs",
             "deadline_s", "max_rtf", "flight_log", "images", "figures", "bands"}


def parse_sweep(data: Any, *, source: str | Path = "<sweep>") -> SweepSpec:
    """Build a :class:`SweepSpec` from the YAML mapping ``data`` (see :func:`load_sweep`)."""
    import missions

    src = Path(source)

    def err(entry: str, what: str) -> SweepFileError:  # a message quotes a key or value, never a whole file
        entry = entry if len(entry) <= 100 else entry[:97] + "..."
        return SweepFileError(f"{src}: {entry}: {what if len(what) <= 400 else what[:397] + '...'}")

    if not isinstance(data, dict):
        raise SweepFileError(f"{src}: the sweep file must be a mapping, got {type(data).__name__}")
    unknown = sorted((k for k in data if k not in _TOP_KEYS), key=str)
    if unknown:
        raise err(str(unknown[0]), f"unknown entry; known: {', '.join(sorted(_TOP_KEYS))}")
    if "mission" not in data:
        raise err("mission", f"missing; one of {', '.join(missions.MISSIONS)}")
    mission = data["mission"]
    if not isinstance(mission, str):
        raise err("mission", f"must be a mission name, one of {', '.join(missions.MISSIONS)}; got {_short(mission)}")
    if mission.endswith((".py", ".plan")):  # a mission file or plan: relative to the sweep file, kept absolute
        mp = Path(mission).expanduser()
        mission = str((mp if mp.is_absolute() else src.parent / mp).resolve())
    try:
        mission_mod = missions.load(mission)
    except ValueError as exc:
        raise err("mission", str(exc)) from None
    backend = _enum(Backend, data.get("backend", "embedded"), err("backend", ""))
    aiding = _enum(AidingMode, data.get("aiding", "emulated"), err("aiding", ""))
    radar_aiding = _enum(RadarAiding, data.get("radar_aiding", "flow"), err("radar_aiding", ""))
    mission_keys = set(getattr(mission_mod, "DEFAULTS", {}))

    def check_param(entry: str, key: Any, value: Any) -> tuple[str, Any]:
        if not isinstance(key, str):
            raise err(entry, f"parameter names are strings, got {key!r}")
        return key, _validate_param(key, value, backend, str(mission), mission_keys, lambda w: err(f"{entry}", w))

    def number(entry: str, default: float) -> float:
        v = data.get(entry, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise err(entry, f"must be a number, got {_short(v)}")
        try:
            return float(v)
        except OverflowError:
            raise err(entry, f"must be a finite number, got {_short(v)}") from None

    for entry, kinds, what in (("flight_log", (bool,), "true or false"), ("px4_path", (str, type(None)), "a path"),
                               ("name", (str, int, float), "a string")):
        if entry in data and not isinstance(data[entry], kinds):
            raise err(entry, f"must be {what}, got {_short(data[entry])}")
    images = data.get("images", 0)
    if isinstance(images, bool) or not isinstance(images, int) or images < 0:
        raise err("images", f"must be an integer >= 0, got {_short(images)}")

    fixed: dict[str, Any] = {}
    if "scene" in data:
        fixed[SCENE_KEY] = check_param("scene", SCENE_KEY, data["scene"])[1]
    raw_fixed = data.get("fixed", {}) or {}
    if not isinstance(raw_fixed, dict):
        raise err("fixed", f"must be a mapping of parameter: value, got {type(raw_fixed).__name__}")
    for k, v in raw_fixed.items():
        fixed[k] = check_param(f"fixed.{k}", k, v)[1]

    axes: list[Axis] = []
    raw_vary = data.get("vary", {}) or {}
    if not isinstance(raw_vary, dict):
        raise err("vary", f"must be a mapping of parameter: [values], got {type(raw_vary).__name__}")
    n_product = 1
    for k, vals in raw_vary.items():
        vals = _as_list(vals, err(f"vary.{k}", ""))
        if not vals:
            raise err(f"vary.{k}", "no values")
        n_product *= len(vals)
        if n_product > MAX_RUNS:
            raise err(f"vary.{k}", f"the cross product reaches {n_product} runs, over the limit of {MAX_RUNS} (MAX_RUNS)")
        if k in fixed:
            raise err(f"vary.{k}", "is also fixed")
        if k == SEED_KEY and "seeds" in data:
            raise err(f"vary.{k}", "seeds are given twice (top-level 'seeds' and 'vary.seed')")
        axes.append(Axis(k, tuple(check_param(f"vary.{k}", k, v)[1] for v in vals)))
        if len({json.dumps(v) for v in axes[-1].values}) != len(vals):
            raise err(f"vary.{k}", "repeats a value")

    if "seeds" in data:  # seeds vary fastest: the last axis of the cross product
        seeds = data["seeds"]
        if isinstance(seeds, int) and not isinstance(seeds, bool):
            if not 1 <= seeds <= MAX_RUNS:
                raise err("seeds", f"a count of seeds must be in 1..{MAX_RUNS} (MAX_RUNS), got {_short(seeds)}")
            seeds = list(range(seeds))
        seeds = _as_list(seeds, err("seeds", ""))
        if not seeds:
            raise err("seeds", "no values")
        if len(seeds) * (n_product if raw_vary else 1) > MAX_RUNS:
            raise err("seeds", f"{len(seeds)} seeds make more than {MAX_RUNS} runs (MAX_RUNS)")
        axes.append(Axis(SEED_KEY, tuple(check_param("seeds", SEED_KEY, s)[1] for s in seeds)))
        if len({json.dumps(v) for v in axes[-1].values}) != len(seeds):
            raise err("seeds", "repeats a value")

    run_list = None
    if "runs" in data:
        if raw_vary:
            raise err("runs", "give either 'vary' (a cross product) or 'runs' (a list), not both")
        raw_runs = data["runs"]
        if not isinstance(raw_runs, list) or not raw_runs:
            raise err("runs", "must be a non-empty list of {parameter: value} mappings")
        seed_axis = axes.pop() if axes else None
        if len(raw_runs) * (len(seed_axis.values) if seed_axis else 1) > MAX_RUNS:
            raise err("runs", f"{len(raw_runs)} entries make more than {MAX_RUNS} runs (MAX_RUNS)")
        entries = []
        for i, entry in enumerate(raw_runs):
            if not isinstance(entry, dict):
                raise err(f"runs[{i}]", f"must be a mapping of parameter: value, got {type(entry).__name__}")
            checked = dict(check_param(f"runs[{i}].{k}", k, v) for k, v in entry.items())
            for s in (seed_axis.values if seed_axis and SEED_KEY not in checked else (None,)):
                e = dict(checked)
                if s is not None:
                    e[SEED_KEY] = s
                entries.append(tuple(e.items()))
        run_list = tuple(entries)

    figures = data.get("figures", list(DEFAULT_FIGURES))
    if not isinstance(figures, list) or not all(isinstance(f, str) for f in figures):
        raise err("figures", "must be a list of dotted report figures (sar.acceptance_rate, ...)")
    bands = []
    for i, b in enumerate(_as_list(data.get("bands", []), err("bands", ""))):
        if not isinstance(b, dict) or not {"axis", "low", "high"} <= set(b):
            raise err(f"bands[{i}]", "needs axis, low, high (and optionally label)")
        if any(isinstance(b[k], bool) or not isinstance(b[k], (int, float)) for k in ("low", "high")):
            raise err(f"bands[{i}]", f"low and high must be numbers, got {_short(b['low'])}, {_short(b['high'])}")
        try:
            bands.append(Band(str(b["axis"]), float(b["low"]), float(b["high"]), str(b.get("label", ""))))
        except (TypeError, ValueError, OverflowError) as exc:
            raise err(f"bands[{i}]", str(exc)) from None

    name = str(data.get("name", src.stem))  # a file's stem is one path component already
    if ("name" in data and not SWEEP_NAME.match(name)) or name in ("", ".", "..") or "/" in name or "\\" in name:
        raise err("name", f"{name!r} must be a plain folder name (letters, digits, '._=+-'; no '/', no '..'): "
                          "the default output is runs/sweeps/<name>")
    try:
        spec = SweepSpec(
            name=name, source=src, mission=str(mission), backend=backend, aiding=aiding, radar_aiding=radar_aiding,
            px4_path=data.get("px4_path"), fixed=tuple(fixed.items()), axes=tuple(axes), run_list=run_list,
            deadline_s=number("deadline_s", 900.0), max_rtf=number("max_rtf", 4.0),
            flight_log=bool(data.get("flight_log", False)), images=images,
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
            fly_overrides(spec, r)
        except (TypeError, ValueError, ArithmeticError) as exc:
            raise SweepFileError(f"{src}: run {r.run_id}: {exc}") from None
    return spec


def _short(value: Any, n: int = 60) -> str:
    """``repr(value)`` cut to ``n`` characters."""
    try:
        text = repr(value)
    except ValueError:  # an int too long for repr
        text = f"<{type(value).__name__}>"
    return text if len(text) <= n else text[: n - 3] + "..."


def _enum(cls, value: Any, e: SweepFileError):
    try:
        return cls(value)
    except (ValueError, TypeError):
        raise SweepFileError(f"{e.args[0]}{_short(value)} is not one of {', '.join(m.value for m in cls)}") from None


def _as_list(v: Any, e: SweepFileError) -> list:
    if isinstance(v, (list, tuple)):
        return list(v)
    raise SweepFileError(f"{e.args[0]}must be a list, got {_short(v)}")


def _validate_param(key: str, value: Any, backend: Backend, mission: str, mission_keys: set, err) -> Any:
    """The checked value of parameter ``key``; ``err(what)`` makes the error."""
    from radar_emulator.adc import Impairments

    kind, _, name = key.partition(".")
    try:
        kind_e = ParamKind(kind)
    except ValueError:
        raise err(f"{key!r} is not a parameter; use seed, scene, mission.<name>, autopilot.<name>, "
                  "impairments.front.<field> or impairments.down.<field>") from None
    if value is not None and not isinstance(value, (str, int, float, bool)):
        raise err(f"{key}: a value must be a number, string or boolean, got {type(value).__name__} {_short(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise err(f"{key}: a value must be finite, got {value!r}")
    if kind_e is ParamKind.SEED:
        if name or isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**63:
            raise err(f"seed must be an integer >= 0 (64 bits), got {_short(value)}")
        return value
    if kind_e is ParamKind.SCENE:
        from radar_emulator.scene import available_scenes

        if name or not isinstance(value, str):
            raise err(f"scene must be a scene name or YAML path, got {_short(value)}")
        try:
            known = value in available_scenes() or Path(value).is_file()
        except (OSError, ValueError):  # a name too long for the file system, a NUL byte
            known = False
        if not known:
            raise err(f"unknown scene {_short(value)}; packaged: {', '.join(available_scenes())}")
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


def fly_overrides(spec: SweepSpec, run: RunSpec) -> dict:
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
    kw: dict[str, Any] = dict(mission=spec.mission, backend=spec.backend, px4_path=spec.px4_path, scene=p[SCENE_KEY],
                              seed=p[SEED_KEY], mission_params=mission_params, aiding=spec.aiding,
                              radar_aiding=spec.radar_aiding, max_rtf=spec.max_rtf,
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
