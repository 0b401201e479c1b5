"""``uavsar sim`` (embedded backend) flown by clients this project did not write.

Each test starts ``uavsar sim`` as a subprocess (its own process, as a user would), runs a client
script from ``tests/clients/`` against it (plain pymavlink; MAVSDK's plan importer; MAVSDK offboard
velocity in the style of its examples; a client that drops and reconnects), then sends SIGINT as
Ctrl-C does and reads what it wrote. They bind the fixed ports 14540/14550 (UDP) and 8765 (TCP):
run them in a network namespace of their own beside other flights (``unshare -n``, README).

The live view is tested during the pymavlink flight by a WebSocket client on the Foxglove protocol
(the ``websockets`` package) that subscribes to every advertised channel.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CLIENTS = ROOT / "tests" / "clients"
READY_LINE = "MAVLink API link"
START_TIMEOUT_S = 180.0
"""Wall seconds for the stack to come up (JSBSim, the radars' first frames, the U-Net on a loaded host)."""
CLIENT_TIMEOUT_S = 600.0
"""Wall seconds for a client's whole flight: about 35-60 s of vehicle time at a real-time factor of
0.6-1.3 on this 2-core machine, ten times over for a loaded host (a timeout is an error, not a check)."""
REPORT_TIMEOUT_S = 300.0
"""Wall seconds from SIGINT to the exit: the report's synthetic-array pass and PNGs take 10-40 s."""


class Sim:
    def __init__(self, proc: subprocess.Popen, out: Path) -> None:
        self.proc, self.out = proc, out
        self.stderr: list[str] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.stderr.append(line)
            if READY_LINE in line:
                self.ready.set()

    def interrupt(self) -> int:
        """Ctrl-C: SIGINT, then the exit status."""
        self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(REPORT_TIMEOUT_S)

    def report(self) -> dict:
        return json.loads((self.out / "report.json").read_text())


@contextmanager
def running_sim(out: Path, *args: str):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli.main", "sim", "--out", str(out), *args],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim = Sim(proc, out)
    try:
        if not sim.ready.wait(START_TIMEOUT_S):
            raise AssertionError(f"uavsar sim did not come up: {''.join(sim.stderr)[-2000:]}")
        yield sim
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)


def run_client(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CLIENTS / script), *args], capture_output=True, text=True,
                          timeout=CLIENT_TIMEOUT_S, cwd=CLIENTS, check=False)


def assert_flight(report: dict) -> None:
    """The flight's figures against the truth the simulation produced."""
    assert report["status"] == "completed"
    assert report["sim"]["free_running"] is True
    assert report["sim"]["stopped_by"] == "SIGINT"
    assert report["sim"]["took_off"] is True
    # the acceptance: the autopilot's velocity within 0.05 m/s of truth (MAE over the air time;
    # the lockstep flights measure 0.011-0.026 m/s), and the stability checks
    assert report["odometry"]["velocity_mae_m_s"] <= 0.05
    checks = {c["name"]: c for c in report["checks"]}
    for name in ("autopilot velocity MAE", "max tilt", "no ground contact in flight", "landed and disarmed"):
        assert checks[name]["passed"], checks[name]
    assert report["passed"]
    # some time in the air, however short: free-running, a client's wall-clock legs last as much
    # vehicle time as the host's pace gives them (0.15-0.7 x real time measured here under load;
    # 0.84 s in the air for a 12 s wall-clock script once), so no bound in vehicle seconds here
    assert report["stability"]["in_flight_s"] > 0.0


def assert_log(path: Path) -> dict:
    """The MCAP log reads back: truth, estimate, radar frames over the flight."""
    from harness.logs.reader import FlightLogReader

    recs = FlightLogReader(path, strict=True).read()
    for topic in ("/imu", "/truth/odometry", "/autopilot/odometry", "/aiding/flow", "/aiding/range",
                  "/radar/front/points", "/radar/down/points"):
        assert recs.get(topic), f"{topic} missing from {path}"
    return recs


# ---------------------------------------------------------------------------------------- live view
STATED_RATE_HZ = {
    "/imu": 250.0, "/truth/odometry": 50.0, "/autopilot/odometry": 50.0, "/aiding/flow": 10.0, "/aiding/range": 10.0,
    "/radar/front/points": 10.0, "/radar/down/points": 10.0, "/radar/down/adc": 10.0, "/truth/path": 1.0,
    "/autopilot/path": 1.0, "/checks": 1.0,
}
"""Each channel's rate in vehicle time (docs/sim.md): the physics at 250 Hz, odometry at 50 Hz, one
message per radar frame (10 Hz), paths and checks once a vehicle second."""
PER_WINDOW = ("/sar/window", "/sar/image", "/sar/points")
"""One message per airborne window (the gate's decision) and per accepted window (image, cloud)."""


class LiveClient(threading.Thread):
    """A Foxglove WebSocket client (protocol ``foxglove.sdk.v1``) subscribing to every channel, counting
    messages and keeping their log times (vehicle ns) per topic."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.channels: dict[int, dict] = {}
        self.times: dict[str, list[int]] = {}
        self.payloads: dict[str, bytes] = {}
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._run())
        except BaseException as exc:  # noqa: BLE001 - surfaced by the test
            self.error = exc

    async def _run(self) -> None:
        import websockets

        async with websockets.connect(self.url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
            subs: dict[int, str] = {}
            while not self.stop.is_set():
                try:
                    m = await asyncio.wait_for(ws.recv(), 1.0)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(m, str):
                    d = json.loads(m)
                    if d.get("op") == "advertise":
                        new = []
                        for c in d["channels"]:
                            self.channels[c["id"]] = c
                            sid = len(subs) + len(new) + 1
                            new.append({"id": sid, "channelId": c["id"]})
                            subs[sid] = c["topic"]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif m[0] == 1:  # MessageData: opcode, subscription id u32, log time u64, payload
                    sid, t_ns = struct.unpack_from("<IQ", m, 1)
                    topic = subs.get(sid)
                    if topic is not None:
                        self.times.setdefault(topic, []).append(t_ns)
                        self.payloads.setdefault(topic, bytes(m[13:]))


def assert_live(client: LiveClient, log_path: Path, report: dict) -> None:
    from mcap.reader import make_reader

    assert client.error is None, client.error
    advertised = {c["topic"]: c for c in client.channels.values()}
    # the same channels and schemas as the MCAP flight log
    with open(log_path, "rb") as f:
        summary = make_reader(f).get_summary()
    log_schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    for topic, schema in log_schemas.items():
        assert topic in advertised, f"{topic} in the log, not served live"
        assert advertised[topic]["schemaName"] == schema and advertised[topic]["encoding"] == "cdr"
    for topic, rate in STATED_RATE_HZ.items():
        t = np.asarray(client.times.get(topic, []), float) * 1e-9
        assert t.size > 10 or (rate <= 1.0 and t.size >= 5), f"{topic}: {t.size} messages"
        span = t[-1] - t[0]
        expected = rate * span
        # every message of the span comes through (nothing is dropped at these rates): the count of
        # intervals equals rate x span to one message each end (a span's ends fall between samples)
        assert abs((t.size - 1) - expected) <= 2 + 0.01 * expected, (topic, t.size, span)
    windows = np.asarray(client.times.get("/sar/window", []), float) * 1e-9
    assert windows.size > 20, "the gate's decisions on the airborne windows"
    span = windows[-1] - windows[0]
    # one window per radar frame while airborne (10 Hz); the worker drops none unless 5 s behind
    assert windows.size >= 0.9 * 10.0 * span - 2 - report["live"]["dropped_windows"]
    assert report["sar"]["accepted"] > 0, "the legs at 0.5 m/s across the heading give accepted windows"
    for topic in ("/sar/image", "/sar/points"):
        assert client.times.get(topic), f"{topic}: no accepted window's {topic} came through"
    # the checks channel carries the checks as they change
    from harness.logs.schema import typestore

    doc = json.loads(typestore().deserialize_cdr(client.payloads["/checks"], "std_msgs/msg/String").data)
    assert {c["name"] for c in doc["checks"]} >= {"autopilot velocity MAE", "max tilt"}


# ---------------------------------------------------------------------------------------- the tests
@pytest.mark.flight
@pytest.mark.slow
def test_pymavlink_mission_then_ctrl_c_with_live_view(tmp_path):
    out = tmp_path / "sim"
    with running_sim(out) as sim:
        live = LiveClient("ws://127.0.0.1:8765")
        live.start()
        r = run_client("pymavlink_mission.py", "--url", "udpin:0.0.0.0:14540")
        assert r.returncode == 0, r.stdout + r.stderr
        assert "landed and disarmed" in r.stdout
        time.sleep(1.0)
        live.stop.set()
        live.join(30)
        rc = sim.interrupt()
    assert rc == 0, "".join(sim.stderr)[-3000:]
    report = sim.report()
    assert_flight(report)
    assert report["sim"]["mavlink_received"]["api"]["MISSION_ITEM_INT"] >= 7
    recs = assert_log(out / "flight.mcap")
    assert recs.get("/sar/window")
    for png in report["pngs"]:
        assert (out / png).stat().st_size > 0
    assert not list(out.glob("*.tmp*")), "a temporary file was left behind"
    assert_live(live, out / "flight.mcap", report)


@pytest.mark.flight
@pytest.mark.slow
def test_mavsdk_plan_import(tmp_path):
    out = tmp_path / "sim"
    with running_sim(out, "--no-live") as sim:
        plan = ROOT / "missions" / "plans" / "lab_lateral.plan"
        r = run_client("mavsdk_plan.py", str(plan), "--url", "udpin://0.0.0.0:14540")
        assert r.returncode == 0, r.stdout + r.stderr
        rc = sim.interrupt()
    assert rc == 0, "".join(sim.stderr)[-3000:]
    report = sim.report()
    assert_flight(report)
    # every item of the plan went up through the mission protocol (MAVSDK's importer, not ours)
    n_items = len(json.loads(plan.read_text())["mission"]["items"])
    assert report["sim"]["mavlink_received"]["api"]["MISSION_ITEM_INT"] >= n_items
    assert_log(out / "flight.mcap")


@pytest.mark.flight
@pytest.mark.slow
def test_mavsdk_offboard_velocity(tmp_path):
    out = tmp_path / "sim"
    with running_sim(out, "--no-live") as sim:
        r = run_client("mavsdk_offboard_velocity.py", "--url", "udpin://0.0.0.0:14540")
        assert r.returncode == 0, r.stdout + r.stderr
        rc = sim.interrupt()
    assert rc == 0, "".join(sim.stderr)[-3000:]
    report = sim.report()
    assert_flight(report)
    assert report["sim"]["mavlink_received"]["api"].get("SET_POSITION_TARGET_LOCAL_NED", 0) > 20
    # the north leg flown: the true track reaches north of the start. 0.5 m/s for 3 s of wall time
    # is 1.5 m x the real-time factor the host gave the flight; a quarter of that leaves room for
    # the acceleration and for a pace that dipped during the leg (the bound scales with the host,
    # it does not assume one)
    recs = assert_log(out / "flight.mcap")
    north = np.array([r.p_N[0] for r in recs["/truth/odometry"]])
    assert north.max() - north[0] > 0.25 * 0.5 * 3.0 * min(report["realtime_factor"], 1.0)


@pytest.mark.flight
@pytest.mark.slow
def test_client_that_drops_and_reconnects_is_served_again(tmp_path):
    """A first client arms and disarms, then closes its socket; a second one on the same port is
    answered (heartbeat, arming accepted) and flies the mission; and a ground station on 14550 sees
    the mission the API client uploaded."""
    from pymavlink import mavutil

    out = tmp_path / "sim"
    with running_sim(out, "--no-live") as sim:
        M = mavutil.mavlink
        for attempt in range(2):
            m = mavutil.mavlink_connection("udpin:0.0.0.0:14540", source_system=245, source_component=190)
            assert m.wait_heartbeat(timeout=60) is not None, f"no heartbeat on connection {attempt + 1}"
            m.close()
        r = run_client("pymavlink_mission.py", "--url", "udpin:0.0.0.0:14540")
        assert r.returncode == 0, r.stdout + r.stderr
        gcs = mavutil.mavlink_connection("udpin:0.0.0.0:14550", source_system=255, source_component=190)
        assert gcs.wait_heartbeat(timeout=60) is not None
        gcs.mav.mission_request_list_send(gcs.target_system, gcs.target_component, M.MAV_MISSION_TYPE_MISSION)
        count = gcs.recv_match(type="MISSION_COUNT", blocking=True, timeout=10)
        gcs.close()
        assert count is not None and count.count == 7  # take-off, speed, four waypoints, land
        rc = sim.interrupt()
    assert rc == 0, "".join(sim.stderr)[-3000:]
    assert_flight(sim.report())


def test_sim_refuses_bad_input_and_writes_nothing(tmp_path):
    from harness.cli.main import run

    out = tmp_path / "nothing"
    assert run(["sim", "--out", str(out), "--backend", "px4"]) == 2
    assert run(["sim", "--out", str(out), "--scene", str(tmp_path / "no_scene.yaml")]) == 2
    assert run(["sim", "--out", str(out), "--speed-factor", "0"]) == 2
    assert not out.exists()


@pytest.mark.flight
@pytest.mark.slow
def test_ctrl_c_before_any_flight_writes_a_whole_report(tmp_path):
    """Ctrl-C while the vehicle only waited: a complete report (exit 1: nothing flew, so the flight's
    checks fail), a readable log, no temporary file."""
    out = tmp_path / "sim"
    with running_sim(out, "--no-live") as sim:
        time.sleep(2.0)
        rc = sim.interrupt()
    assert rc == 1, "".join(sim.stderr)[-3000:]
    report = sim.report()
    assert report["sim"]["stopped_by"] == "SIGINT" and report["sim"]["took_off"] is False
    assert not report["passed"]
    assert not list(out.glob("*.tmp*"))
    from harness.logs.reader import FlightLogReader

    assert FlightLogReader(out / "flight.mcap", strict=True).read().get("/imu")


# ---------------------------------------------------------------------------------------- PX4
PX4_SIM_INSTANCE = 7
"""A PX4 instance of its own (ports 4567, 14547, 14587, 18577, 14287) beside the other PX4 tests' 5 and 6."""


PX4_CLIENTS = {
    "pymavlink_mission": (("pymavlink_mission.py", "--url", "udpin:0.0.0.0:{port}"), "landed and disarmed"),
    "mavsdk_plan": (("mavsdk_plan.py", str(ROOT / "missions" / "plans" / "lab_lateral.plan"), "--url",
                     "udpin://0.0.0.0:{port}"), "Landed and disarmed"),
    "mavsdk_offboard_velocity": (("mavsdk_offboard_velocity.py", "--url", "udpin://0.0.0.0:{port}"), "Landed and disarmed"),
}
"""The clients this project did not write, as they run against ``uavsar sim --backend px4``: the
script and its arguments (``{port}``: PX4's API link, 14540 + instance), and what it prints at the end."""


@pytest.mark.px4
@pytest.mark.flight
@pytest.mark.slow
@pytest.mark.parametrize("client", sorted(PX4_CLIENTS))
def test_clients_fly_against_uavsar_sim_on_px4_then_ctrl_c(tmp_path, px4_path, client):
    """``uavsar sim --backend px4``: a plain pymavlink mission (take-off / four waypoints / land in
    AUTO.MISSION), MAVSDK's own plan import and a MAVSDK offboard velocity script each fly a real PX4
    SITL on the simulated vehicle, GPS-denied (the harness set the EKF origin as a ground station
    would); Ctrl-C writes the report, the flight log and keeps the ULog."""
    from harness.autopilots.px4.discover import check_ports

    taken = [f"{n} {p['port']}" for n, p in check_ports(PX4_SIM_INSTANCE).items() if not p["free"]]
    if taken:
        pytest.skip(f"PX4 instance {PX4_SIM_INSTANCE} ports taken ({', '.join(taken)})")
    out = tmp_path / "sim"
    args, done_line = PX4_CLIENTS[client]
    with running_sim(out, "--backend", "px4", "--px4", str(px4_path.binary), "--instance", str(PX4_SIM_INSTANCE)) as sim:
        r = run_client(args[0], *(a.format(port=14540 + PX4_SIM_INSTANCE) for a in args[1:]))
        assert r.returncode == 0, r.stdout + r.stderr + "".join(sim.stderr)[-3000:]
        assert done_line in r.stdout
        rc = sim.interrupt()
    assert rc == 0, "".join(sim.stderr)[-3000:]
    report = sim.report()
    assert report["backend"] == "px4" and report["sim"]["origin"]["confirmed_at_s"] is not None
    assert report["status"] == "completed" and report["sim"]["took_off"] is True
    # ekf2 (from PX4's ULog) against the simulation's truth: the issue's 0.05 m/s, and the stability checks
    assert report["odometry"]["velocity_mae_m_s"] <= 0.05
    checks = {c["name"]: c for c in report["checks"]}
    for name in ("autopilot velocity MAE", "max tilt", "no ground contact in flight", "landed and disarmed"):
        assert checks[name]["passed"], checks[name]
    assert report["stability"]["in_flight_s"] > 0.0
    assert_log(out / "flight.mcap")
    assert report["px4"]["ulogs"] and Path(report["px4"]["ulogs"][-1]).stat().st_size > 0
