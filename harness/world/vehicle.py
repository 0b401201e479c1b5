"""Quadrotor of the paper's class (Holybro X500-like) flown by JSBSim.

JSBSim (``harness/world/models/aircraft/x500/x500.xml``) integrates the rigid body, gravity and the
WGS84 Earth, the standard atmosphere, wind, body drag and the ground contacts. JSBSim has no
multirotor module, so the rotors are external reactions whose magnitudes this module sets at
every JSBSim step from a first-order motor model:

.. math::

    \\dot\\omega_i = (\\omega_{cmd,i} - \\omega_i) / \\tau, \\qquad
    \\omega_{cmd,i} = u_i\\, \\omega_{max}, \\quad u_i \\in [0, 1]

    T_i = k_T \\omega_i^2 \\ (\\text{along body } -z), \\qquad
    Q_z = \\sum_i s_i\\, k_Q \\omega_i^2 \\ (\\text{about body } +z),

with ``s_i = +1`` for a counter-clockwise rotor (seen from above; its reaction torque turns the
body clockwise, i.e. positive yaw in FRD) and ``-1`` for a clockwise one. The motor ODE is
discretised exactly over each JSBSim step (``omega += (omega_cmd - omega)(1 - exp(-dt/tau))``).

Rotor order is PX4's Quadrotor X (``CA_ROTORn`` and HIL_ACTUATOR_CONTROLS ``controls[0..3]``):
0 front-right CCW, 1 rear-left CCW, 2 front-left CW, 3 rear-right CW.

Local frame: NED with its origin on the ground at :class:`GeoOrigin`; the ground is the level
terrain at the origin's altitude. North and east come from JSBSim's geodetic position through
the WGS84 meridian/normal radii at the origin (error below 1 mm within 100 m of the origin);
down is minus JSBSim's height above the ground (``position/h-agl-ft``), so ``p_N[2] = 0`` is the
ground wherever the vehicle is.
"""

from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, fields
from pathlib import Path

import jsbsim
import numpy as np

from harness.world.wind import WindModel, WindParams

__all__ = [
    "VehicleError",
    "MODELS_DIR",
    "GeoOrigin",
    "VehicleParams",
    "VehicleState",
    "Vehicle",
    "G0_M_S2",
]

MODELS_DIR = Path(__file__).resolve().parent / "models"
"""JSBSim root with ``aircraft/x500/x500.xml``."""

G0_M_S2 = 9.80665
"""Standard gravity [m/s^2]."""

_FT = 0.3048  # m per ft
_LBF = 4.4482216152605  # N per lbf
_SLUG = 14.593902937206  # kg per slug
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3

# rotor spin seen from above, PX4 Quadrotor X order: +1 CCW, -1 CW
_PX4_QUAD_X_SPIN = (1, 1, -1, -1)
# rotor position signs (x forward, y right) in PX4 Quadrotor X order
_PX4_QUAD_X_SIGNS = ((1, 1), (-1, -1), (1, -1), (-1, 1))


class VehicleError(ValueError):
    """Bad vehicle parameters or commands."""


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic origin of the local NED frame, on the ground (PX4 SITL's default home).

    Attributes
    ----------
    lat_deg, lon_deg : float
        WGS84 latitude and longitude [deg].
    alt_m : float
        Altitude of the ground above the ellipsoid (JSBSim's "sea level") [m].
    """

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not (-89.0 <= self.lat_deg <= 89.0):
            raise VehicleError(f"GeoOrigin.lat_deg must be in [-89, 89], got {self.lat_deg}")
        if not (-180.0 <= self.lon_deg <= 180.0):
            raise VehicleError(f"GeoOrigin.lon_deg must be in [-180, 180], got {self.lon_deg}")
        if not (-400.0 <= self.alt_m <= 8000.0):
            raise VehicleError(f"GeoOrigin.alt_m must be in [-400, 8000], got {self.alt_m}")

    @property
    def meridian_radius_m(self) -> float:
        """WGS84 meridian radius ``M = a (1 - e^2) / (1 - e^2 sin^2 phi)^{3/2}`` at the origin [m]."""
        s2 = math.sin(math.radians(self.lat_deg)) ** 2
        return _WGS84_A * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s2) ** 1.5

    @property
    def east_radius_m(self) -> float:
        """Radius of the parallel ``N cos phi`` with ``N = a / sqrt(1 - e^2 sin^2 phi)`` [m]."""
        phi = math.radians(self.lat_deg)
        return _WGS84_A / math.sqrt(1 - _WGS84_E2 * math.sin(phi) ** 2) * math.cos(phi)


def _vec(x, n: int, name: str) -> tuple[float, ...]:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise VehicleError(f"{name} must be {n} finite numbers, got {x!r}")
    return tuple(float(v) for v in a)


@dataclass(frozen=True)
class VehicleParams:
    """An X500-class quadrotor: 2.0 kg with sensors, 0.25 m arms, 10 x 4.5 in props.

    Rotor coefficients from the static-thrust relations ``T = C_T rho n^2 D^4`` and
    ``Q = C_P rho n^2 D^5 / (2 pi)`` for a 10 x 4.5 in prop (C_T ~ 0.11, C_P ~ 0.045, D = 0.254 m,
    ``n = omega / 2 pi``): ``k_T ~ 1.4e-5 N/(rad/s)^2``, ``k_Q / k_T ~ 0.016 m`` (the Gazebo x500's
    moment constant), about 14 N per rotor at ``omega_max = 1000 rad/s`` (2216 880 KV motors on
    4S): thrust-to-weight 2.85 and hover throttle 0.59. Inertia is Gazebo's x500.

    Attributes
    ----------
    mass_kg : float
    inertia_kg_m2 : (3,) tuple
        Principal moments of inertia about body x, y, z (FRD) [kg m^2].
    arm_length_m : float
        CG to rotor hub, in the horizontal plane; the hubs sit at 45 deg (X configuration).
    rotor_height_m : float
        Height of the rotor plane above the CG [m] (hub z_B = -rotor_height_m).
    kT_N_per_rad2_s2 : float
        Thrust coefficient ``T = kT omega^2`` [N / (rad/s)^2].
    kQ_N_m_per_rad2_s2 : float
        Torque coefficient ``Q = kQ omega^2`` [N m / (rad/s)^2].
    tau_motor_s : float
        Motor (ESC + rotor) first-order time constant [s].
    rotor_speed_max_rad_s : float
        Rotor speed at command 1.0 [rad/s].
    drag_cda_m2 : float
        Body drag area ``C_D A`` (isotropic, quadratic) [m^2].
    rate_damping_N_m_s : float
        Rotational damping ``M = -c omega`` [N m s / rad].
    leg_height_m, foot_half_x_m, foot_half_y_m : float
        The four feet sit ``leg_height_m`` below the CG at ``(+-foot_half_x_m, +-foot_half_y_m)``.
    ground_spring_N_m, ground_damping_N_s_m : float
        Spring and damper of each foot on the ground.
    ground_static_friction, ground_dynamic_friction : float
        Coulomb friction coefficients of the feet.
    """

    mass_kg: float = 2.0
    inertia_kg_m2: tuple[float, float, float] = (0.0217, 0.0217, 0.04)
    arm_length_m: float = 0.25
    rotor_height_m: float = 0.04
    kT_N_per_rad2_s2: float = 1.4e-5
    kQ_N_m_per_rad2_s2: float = 2.3e-7
    tau_motor_s: float = 0.025
    rotor_speed_max_rad_s: float = 1000.0
    drag_cda_m2: float = 0.04
    rate_damping_N_m_s: float = 0.005
    leg_height_m: float = 0.12
    foot_half_x_m: float = 0.10
    foot_half_y_m: float = 0.12
    ground_spring_N_m: float = 2000.0
    ground_damping_N_s_m: float = 60.0
    ground_static_friction: float = 0.9
    ground_dynamic_friction: float = 0.7

    def __post_init__(self) -> None:
        object.__setattr__(self, "inertia_kg_m2", _vec(self.inertia_kg_m2, 3, "VehicleParams.inertia_kg_m2"))
        for f in fields(self):
            if f.name == "inertia_kg_m2":
                continue
            v = getattr(self, f.name)
            nonneg = f.name in ("drag_cda_m2", "rate_damping_N_m_s", "rotor_height_m")
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v >= 0 if nonneg else v > 0)):
                raise VehicleError(f"VehicleParams.{f.name} must be a finite number {'>=' if nonneg else '>'} 0, got {v!r}")
        if min(self.inertia_kg_m2) <= 0:
            raise VehicleError(f"VehicleParams.inertia_kg_m2 must be positive, got {self.inertia_kg_m2}")
        if self.max_thrust_N <= self.mass_kg * G0_M_S2:
            raise VehicleError(
                f"VehicleParams cannot hover: max thrust {self.max_thrust_N:.2f} N <= weight {self.mass_kg * G0_M_S2:.2f} N"
            )

    @property
    def rotor_positions_B_m(self) -> np.ndarray:
        """Rotor hubs in body FRD, PX4 Quadrotor X order, shape (4, 3) [m]:
        ``(s_x l / sqrt 2, s_y l / sqrt 2, -h)`` with signs FR, RL, FL, RR."""
        d = self.arm_length_m / math.sqrt(2.0)
        return np.array([[sx * d, sy * d, -self.rotor_height_m] for sx, sy in _PX4_QUAD_X_SIGNS])

    @property
    def rotor_spin(self) -> np.ndarray:
        """Spin of each rotor seen from above, +1 CCW, -1 CW (PX4 ``CA_ROTORn_KM`` sign), (4,)."""
        return np.array(_PX4_QUAD_X_SPIN, dtype=float)

    @property
    def feet_B_m(self) -> np.ndarray:
        """Ground-contact points in body FRD, order FR, RL, FL, RR, shape (4, 3) [m]."""
        return np.array(
            [[sx * self.foot_half_x_m, sy * self.foot_half_y_m, self.leg_height_m] for sx, sy in _PX4_QUAD_X_SIGNS]
        )

    @property
    def max_thrust_N(self) -> float:
        """Total thrust at full command ``4 kT omega_max^2`` [N]."""
        return 4.0 * self.kT_N_per_rad2_s2 * self.rotor_speed_max_rad_s**2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed for hover ``sqrt(m g0 / (4 kT))`` [rad/s]."""
        return math.sqrt(self.mass_kg * G0_M_S2 / (4.0 * self.kT_N_per_rad2_s2))

    @property
    def hover_throttle(self) -> float:
        """Normalised motor command for hover ``omega_hover / omega_max = sqrt(m g0 / T_max)``."""
        return self.hover_rotor_speed_rad_s / self.rotor_speed_max_rad_s

    @property
    def rest_height_m(self) -> float:
        """Height of the CG above the ground at rest: ``leg_height - m g0 / (4 k_spring)`` [m]."""
        return self.leg_height_m - self.mass_kg * G0_M_S2 / (4.0 * self.ground_spring_N_m)


@dataclass(frozen=True)
class VehicleState:
    """Ground truth of the vehicle at ``t_s``.

    Attributes
    ----------
    t_s : float
        Simulation time [s].
    p_N : (3,) array
        Body origin (CG) in local NED [m]; the ground is ``p_N[2] = 0``.
    v_N : (3,) array
        Velocity relative to the ground, NED [m/s].
    q_NB : (4,) array
        Attitude body FRD -> NED, scipy order **x, y, z, w**.
    omega_B : (3,) array
        Body rates relative to the Earth, FRD [rad/s].
    specific_force_B : (3,) array
        Non-gravitational force / mass, FRD [m/s^2]: what an ideal accelerometer at the CG reads
        (``(0, 0, -g)`` at rest); the mean over the step that ended at ``t_s``.
    a_N : (3,) array
        Acceleration relative to the ground, NED, the mean over the step that ended at ``t_s``:
        ``(v_N(t) - v_N(t - dt)) / dt`` [m/s^2] (zero in the state :meth:`Vehicle.reset` returns).
        It differs from ``R_NB f_B + g`` by the Earth-rotation terms JSBSim models (the
        centrifugal part of gravity, about 0.016 m/s^2 vertical at 47 deg latitude).
    on_ground : bool
        True while any foot carries load.
    rotor_speed_rad_s : (4,) array
        Rotor speeds, PX4 order [rad/s].
    lat_deg, lon_deg, alt_m : float
        WGS84 position (altitude above the ellipsoid) for HIL_STATE_QUATERNION and the barometer.
    wind_N_m_s : (3,) array
        Air-mass velocity acting during the last step, NED [m/s].
    """

    t_s: float
    p_N: np.ndarray
    v_N: np.ndarray
    q_NB: np.ndarray
    omega_B: np.ndarray
    specific_force_B: np.ndarray
    a_N: np.ndarray
    on_ground: bool
    rotor_speed_rad_s: np.ndarray
    lat_deg: float = float("nan")
    lon_deg: float = float("nan")
    alt_m: float = float("nan")
    wind_N_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name, n in (("p_N", 3), ("v_N", 3), ("q_NB", 4), ("omega_B", 3), ("specific_force_B", 3),
                        ("a_N", 3), ("rotor_speed_rad_s", 4), ("wind_N_m_s", 3)):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != (n,):
                raise VehicleError(f"VehicleState.{name} must have shape ({n},), got {a.shape}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def R_NB(self) -> np.ndarray:
        """Rotation body FRD -> NED, (3, 3)."""
        x, y, z, w = self.q_NB
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])

    @property
    def euler_rad(self) -> np.ndarray:
        """Roll, pitch, yaw (ZYX Tait-Bryan, NED/FRD) [rad], (3,)."""
        R = self.R_NB
        return np.array([
            math.atan2(R[2, 1], R[2, 2]),
            -math.asin(max(-1.0, min(1.0, R[2, 0]))),
            math.atan2(R[1, 0], R[0, 0]),
        ])

    @property
    def height_m(self) -> float:
        """Height of the CG above the ground ``-p_N[2]`` [m]."""
        return -float(self.p_N[2])


def _set_location(el: ET.Element, p_B_m: np.ndarray) -> None:
    """Write a body FRD point [m] as a JSBSim structural location (x aft, y right, z up) [m]."""
    loc = el.find("location")
    loc.set("unit", "M")
    for axis, value in zip("xyz", (-p_B_m[0], p_B_m[1], -p_B_m[2])):
        loc.find(axis).text = f" {value:.6g} "


def render_model(params: VehicleParams, root_dir: Path) -> Path:
    """Write ``aircraft/x500/x500.xml`` under ``root_dir`` with the numbers of ``params``.

    The model in ``harness/world/models`` is the template: mass, inertia, rotor hubs, feet, contact
    coefficients and the aerodynamic coefficients are replaced; the structure stays.

    Returns
    -------
    Path of the aircraft directory (``root_dir / "aircraft"``).
    """
    tree = ET.parse(MODELS_DIR / "aircraft" / "x500" / "x500.xml")
    root = tree.getroot()
    mb = root.find("mass_balance")
    mb.find("emptywt").text = f" {params.mass_kg:.9g} "
    for name, value in zip(("ixx", "iyy", "izz"), params.inertia_kg_m2):
        mb.find(name).text = f" {value:.9g} "
    contacts = root.find("ground_reactions").findall("contact")
    if len(contacts) != 4:
        raise VehicleError(f"x500.xml must have 4 contacts, found {len(contacts)}")
    for el, p in zip(contacts, params.feet_B_m):
        _set_location(el, p)
        el.find("spring_coeff").text = f" {params.ground_spring_N_m:.9g} "
        el.find("damping_coeff").text = f" {params.ground_damping_N_s_m:.9g} "
        el.find("static_friction").text = f" {params.ground_static_friction:.9g} "
        el.find("dynamic_friction").text = f" {params.ground_dynamic_friction:.9g} "
    forces = root.find("external_reactions").findall("force")
    for el, p in zip(forces, params.rotor_positions_B_m):
        _set_location(el, p)
    for prop in root.find("aerodynamics").findall("property"):
        name = prop.text.strip()
        if name == "aero/x500/cda-ft2":
            prop.set("value", f"{params.drag_cda_m2 / _FT**2:.9g}")
        elif name == "aero/x500/rate-damping-lbsft_s":
            prop.set("value", f"{params.rate_damping_N_m_s / (_LBF * _FT):.9g}")
    out = Path(root_dir) / "aircraft" / "x500"
    out.mkdir(parents=True, exist_ok=True)
    tree.write(out / "x500.xml", xml_declaration=True, encoding="utf-8")
    return out.parent


class Vehicle:
    """The quadrotor in JSBSim, stepped at ``dt_s`` with normalised motor commands.

    Parameters
    ----------
    params : VehicleParams or None
        Defaults to ``VehicleParams()``.
    dt_s : float
        Step of :meth:`step` [s] (250 Hz by default, PX4's HIL_SENSOR rate).
    wind : WindParams or None
        Steady wind and gusts; None for still air.
    rng : numpy.random.Generator or None
        Drives the gusts (required when ``wind`` has gusts).
    start_N : (3,) sequence
        Initial CG position, NED [m]. A down value above the resting height (e.g. ``(0, 0, 0)``)
        places the vehicle at rest on its feet.
    yaw_rad : float
        Initial heading (NED yaw, from north towards east) [rad].
    origin : GeoOrigin or None
        Geodetic origin of the NED frame and the ground altitude.
    substeps : int
        JSBSim steps per :meth:`step` (JSBSim runs at ``dt_s / substeps``; default 500 Hz).
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        dt_s: float = 1.0 / 250.0,
        wind: WindParams | None = None,
        rng: np.random.Generator | None = None,
        start_N: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        origin: GeoOrigin | None = None,
        substeps: int = 2,
    ) -> None:
        self.params = params if params is not None else VehicleParams()
        self.origin = origin if origin is not None else GeoOrigin()
        if not (isinstance(dt_s, (int, float)) and 0 < dt_s <= 1.0 / 100.0):
            raise VehicleError(f"dt_s must be in (0, 0.01] s, got {dt_s!r}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise VehicleError(f"substeps must be an int >= 1, got {substeps!r}")
        if dt_s / substeps > 1.0 / 250.0 + 1e-12:
            raise VehicleError(f"JSBSim step dt_s / substeps = {dt_s / substeps:.4g} s exceeds 1/250 s")
        if wind is not None and wind.has_gusts and rng is None:
            raise VehicleError("wind with gusts needs rng: np.random.Generator")
        self.dt_s = float(dt_s)
        self.substeps = substeps
        self._dt_jsb = self.dt_s / substeps
        self._wind = WindModel(wind, rng) if wind is not None else None
        self._alpha = 1.0 - math.exp(-self._dt_jsb / self.params.tau_motor_s)

        jsbsim.FGJSBBase().debug_lvl = 0  # silence JSBSim's console banner and load messages
        self._tmp = tempfile.TemporaryDirectory(prefix="uavsar_x500_")
        aircraft_dir = render_model(self.params, Path(self._tmp.name))
        self._fdm = jsbsim.FGFDMExec(str(MODELS_DIR))
        self._fdm.set_debug_level(0)
        if not self._fdm.load_model_with_paths("x500", str(aircraft_dir), str(MODELS_DIR / "engine"),
                                               str(MODELS_DIR / "systems")):
            raise VehicleError(f"JSBSim failed to load the x500 model from {aircraft_dir}")
        self._fdm.set_dt(self._dt_jsb)
        pm = self._fdm.get_property_manager()

        def node(name: str):
            n = pm.get_node(name, False)
            if n is None:
                raise VehicleError(f"JSBSim property {name} missing from the x500 model")
            return n

        self._n_thrust = [node(f"external_reactions/rotor{i}/magnitude") for i in range(1, 5)]
        self._n_yaw = node("external_reactions/rotor_yaw/magnitude-lbsft")
        self._n_force = [node(f"forces/fb{a}-total-lbs") for a in "xyz"]
        self._n_gear_z = node("forces/fbz-gear-lbs")
        self._n_wind = [node(f"atmosphere/wind-{a}-fps") for a in ("north", "east", "down")]
        self._n_read = [node(n) for n in (
            "position/lat-geod-rad", "position/long-gc-rad", "position/h-agl-ft",
            "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
            "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
            "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
            "inertia/mass-slugs",
        )]
        self._kT_lbf = self.params.kT_N_per_rad2_s2 / _LBF
        self._kQ_spin_lbsft = self.params.kQ_N_m_per_rad2_s2 / (_LBF * _FT) * self.params.rotor_spin
        self.reset(start_N=start_N, yaw_rad=yaw_rad)

    # ------------------------------------------------------------------ set-up
    def reset(
        self,
        start_N: tuple[float, float, float] | np.ndarray | None = None,
        yaw_rad: float | None = None,
        throttle: float = 0.0,
    ) -> VehicleState:
        """Put the vehicle at ``start_N`` with heading ``yaw_rad``, at rest, time 0.

        Parameters
        ----------
        start_N, yaw_rad
            As in the constructor; None keeps the previous value.
        throttle : float
            Initial rotor speed as a motor command in [0, 1] (``params.hover_throttle`` starts a
            hover in the air).
        """
        if start_N is not None:
            self._start_N = np.array(_vec(start_N, 3, "start_N"))
        if yaw_rad is not None:
            if not math.isfinite(yaw_rad):
                raise VehicleError(f"yaw_rad must be finite, got {yaw_rad!r}")
            self._yaw_rad = float(yaw_rad)
        if not (0.0 <= throttle <= 1.0):
            raise VehicleError(f"throttle must be in [0, 1], got {throttle!r}")
        p = self.params
        o = self.origin
        height_m = max(-float(self._start_N[2]), p.rest_height_m)
        fdm = self._fdm
        fdm["ic/lat-geod-deg"] = o.lat_deg + math.degrees(self._start_N[0] / o.meridian_radius_m)
        fdm["ic/long-gc-deg"] = o.lon_deg + math.degrees(self._start_N[1] / o.east_radius_m)
        fdm["ic/terrain-elevation-ft"] = o.alt_m / _FT
        fdm["ic/h-agl-ft"] = height_m / _FT
        fdm["ic/psi-true-deg"] = math.degrees(self._yaw_rad) % 360.0
        for name in ("ic/phi-deg", "ic/theta-deg", "ic/u-fps", "ic/v-fps", "ic/w-fps",
                     "ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"):
            fdm[name] = 0.0
        self._omega = np.full(4, throttle * p.rotor_speed_max_rad_s)
        self._omega_cmd = self._omega.copy()
        if self._wind is not None:
            self._wind.reset()
        wind_N = self._wind.wind_N_m_s if self._wind is not None else np.zeros(3)
        self._apply_wind(wind_N)
        self._apply_rotors()
        fdm.reset_to_initial_conditions(0)
        self._apply_wind(wind_N)
        self._k = 0
        self._state = None
        self._state = self._read_state(self._force_lbs(), wind_N)
        return self._state

    # ------------------------------------------------------------------ stepping
    def _apply_wind(self, wind_N: np.ndarray) -> None:
        for n, w in zip(self._n_wind, wind_N):
            n.set_double_value(float(w) / _FT)

    def _apply_rotors(self) -> None:
        w2 = self._omega * self._omega
        for n, t in zip(self._n_thrust, self._kT_lbf * w2):
            n.set_double_value(float(t))
        self._n_yaw.set_double_value(float(np.dot(self._kQ_spin_lbsft, w2)))

    def _force_lbs(self) -> np.ndarray:
        return np.array([n.get_double_value() for n in self._n_force])

    def step(self, motor_cmd: np.ndarray) -> VehicleState:
        """Advance by ``dt_s`` with motor commands held.

        Parameters
        ----------
        motor_cmd : (4,) array
            Normalised commands in PX4 Quadrotor X order (HIL_ACTUATOR_CONTROLS controls[0..3]);
            values are clipped to [0, 1].

        Returns
        -------
        VehicleState at the end of the step.
        """
        u = np.asarray(motor_cmd, dtype=float)
        if u.shape != (4,):
            raise VehicleError(f"motor_cmd must have shape (4,), got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise VehicleError(f"motor_cmd must be finite, got {u.tolist()}")
        self._omega_cmd = np.clip(u, 0.0, 1.0) * self.params.rotor_speed_max_rad_s
        wind_N = self._wind.step(self.dt_s) if self._wind is not None else np.zeros(3)
        self._apply_wind(wind_N)
        f_sum = np.zeros(3)
        for _ in range(self.substeps):
            self._omega += (self._omega_cmd - self._omega) * self._alpha
            self._apply_rotors()
            self._fdm.run()
            f_sum += self._force_lbs()
        self._k += 1
        self._state = self._read_state(f_sum / self.substeps, wind_N)
        return self._state

    def _read_state(self, force_B_lbs: np.ndarray, wind_N: np.ndarray) -> VehicleState:
        (lat, lon, hagl_ft, vn, ve, vd, phi, theta, psi, p, q, r, m_slug) = (
            n.get_double_value() for n in self._n_read)
        o = self.origin
        p_N = np.array([
            (math.degrees(lat) - o.lat_deg) * math.radians(1.0) * o.meridian_radius_m,
            (math.degrees(lon) - o.lon_deg) * math.radians(1.0) * o.east_radius_m,
            -hagl_ft * _FT,
        ])
        cr, sr = math.cos(phi / 2), math.sin(phi / 2)
        cp, sp = math.cos(theta / 2), math.sin(theta / 2)
        cy, sy = math.cos(psi / 2), math.sin(psi / 2)
        q_NB = np.array([
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ])
        if q_NB[3] < 0:
            q_NB = -q_NB
        f_B = force_B_lbs / m_slug * _FT  # lbf / slug = ft/s^2
        state = VehicleState(
            t_s=self._k * self.dt_s,
            p_N=p_N,
            v_N=np.array([vn, ve, vd]) * _FT,
            q_NB=q_NB,
            omega_B=np.array([p, q, r]),
            specific_force_B=f_B,
            a_N=np.zeros(3),
            on_ground=self._n_gear_z.get_double_value() != 0.0,
            rotor_speed_rad_s=self._omega.copy(),
            lat_deg=math.degrees(lat),
            lon_deg=math.degrees(lon),
            alt_m=o.alt_m + hagl_ft * _FT,
            wind_N_m_s=wind_N,
        )
        prev = getattr(self, "_state", None)
        if self._k > 0 and prev is not None:
            a_N = (state.v_N - prev.v_N) / self.dt_s
            a_N.setflags(write=False)
            object.__setattr__(state, "a_N", a_N)
        return state

    # ------------------------------------------------------------------ access
    @property
    def state(self) -> VehicleState:
        """The latest state."""
        return self._state

    @property
    def t_s(self) -> float:
        """Simulation time [s] (steps times ``dt_s``)."""
        return self._k * self.dt_s
