"""Finding PX4 and choosing its parameter set, on fake build trees made here (no PX4 needed)."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from harness.autopilots.px4.discover import (
    FoundBy,
    Px4NotFound,
    Px4Version,
    Px4VersionError,
    find_px4,
    instance_ports,
    params_file_for,
    port_free,
    px4_doctor,
)
from harness.autopilots.px4.runner import ParamFileError, read_params, rc_params_script


def make_build(root: Path, tag: str | None = "v1.15.3") -> Path:
    """A minimal px4_sitl_default layout: bin/px4, etc/init.d-posix/rcS, the airframe, the version header."""
    b = root / "build" / "px4_sitl_default"
    (b / "bin").mkdir(parents=True)
    (b / "bin" / "px4").write_bytes(b"\x7fELF fake px4\x00")
    (b / "bin" / "px4").chmod(0o755)
    (b / "etc" / "init.d-posix" / "airframes").mkdir(parents=True)
    (b / "etc" / "init.d-posix" / "rcS").write_text("#!/bin/sh\n")
    (b / "etc" / "init.d-posix" / "airframes" / "10016_none_iris").write_text("")
    if tag is not None:
        (b / "src" / "lib" / "version").mkdir(parents=True)
        (b / "src" / "lib" / "version" / "build_git_version.h").write_text(f'#define PX4_GIT_TAG_STR "{tag}"\n')
    return b


def test_forms_of_the_path_and_the_order(tmp_path):
    tree = tmp_path / "PX4-Autopilot"
    b = make_build(tree)
    env: dict = {"PATH": ""}
    for p in (tree, b, b / "bin" / "px4"):  # source tree, build dir, the binary
        inst = find_px4(p, env=env)
        assert inst.binary == (b / "bin" / "px4").resolve() and inst.found_by is FoundBy.ARGUMENT
        assert inst.version == Px4Version(1, 15, 3) and "none_iris" in inst.airframes
        assert inst.params_file().name == "px4_v1_15.params" and inst.params_file().is_file()
    other = make_build(tmp_path / "other", "v1.15.1")
    assert find_px4(None, env={"PX4_SITL": str(other), "PATH": ""}).found_by is FoundBy.ENV
    # PATH: the binary on PATH, found last
    inst = find_px4(None, env={"PATH": str(b / "bin")})
    assert inst.found_by is FoundBy.PATH and inst.version.patch == 3
    # the argument wins over PX4_SITL
    assert find_px4(tree, env={"PX4_SITL": str(other), "PATH": ""}).version.patch == 3


def test_not_found_says_how_to_point_at_px4(tmp_path):
    with pytest.raises(Px4NotFound, match="--px4 PATH.*PX4_SITL.*px4 on PATH"):
        find_px4(None, env={"PATH": str(tmp_path)})
    with pytest.raises(Px4NotFound, match="argument"):
        find_px4(tmp_path / "nowhere", env={"PATH": ""})


def test_version_from_binary_when_no_header(tmp_path):
    b = make_build(tmp_path, tag=None)
    (b / "bin" / "px4").write_bytes(b"\x00junk\x00v1.15.3\x00more v1.15.3\x00 v2.0.0\x00")
    assert find_px4(b, env={"PATH": ""}).version == Px4Version(1, 15, 3)


def test_unknown_version_is_refused_not_guessed():
    assert Px4Version.parse("v1.15.3-dirty") == Px4Version(1, 15, 3)
    assert Px4Version.parse("1.16.0-rc1-12-gabcdef") > Px4Version(1, 15, 9)
    with pytest.raises(Px4VersionError, match="no parameter set.*known: 1.15"):
        params_file_for(Px4Version(1, 17, 0))
    with pytest.raises(Px4VersionError, match="unknown"):
        params_file_for(None)
    with pytest.raises(Px4VersionError):
        Px4Version.parse("main")


def test_params_file_parses_and_has_the_gps_denied_core():
    p = read_params(params_file_for(Px4Version(1, 15, 3)))
    # the working set: no GPS, flow on, range as height reference, arm without GPS
    assert p["EKF2_GPS_CTRL"] == 0 and p["SYS_HAS_GPS"] == 0 and p["EKF2_OF_CTRL"] == 1
    assert p["EKF2_RNG_CTRL"] in (1, 2) and p["EKF2_HGT_REF"] == 2 and p["COM_ARM_WO_GPS"] == 1
    assert p["COM_RCL_EXCEPT"] & 4  # offboard not interrupted by RC loss
    assert all(len(k) <= 16 for k in p)
    script = rc_params_script(p)
    assert script.count("param set ") == len(p)


def test_params_file_errors(tmp_path):
    f = tmp_path / "bad.params"
    f.write_text("EKF2_OF_CTRL 1\nEKF2_OF_CTRL 0\n")
    with pytest.raises(ParamFileError, match="set twice"):
        read_params(f)
    f.write_text("lowercase 1\n")
    with pytest.raises(ParamFileError, match="NAME VALUE"):
        read_params(f)


def test_doctor_reports_ports(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", "")
    monkeypatch.delenv("PX4_SITL", raising=False)
    rep = px4_doctor(make_build(tmp_path), instance=7)
    assert rep["found"] and rep["version"] == "1.15.3" and rep["has_none_iris"]
    assert set(rep["ports"]) == {"simulator", "offboard_api", "offboard_local", "gcs_local"}
    assert [rep["ports"][k]["port"] for k in ("simulator", "offboard_api", "offboard_local", "gcs_local")] == [4567, 14547, 14587, 18577]
    with socket.socket() as s:  # take the simulator port: the doctor must say so
        try:
            s.bind(("127.0.0.1", 4567))
        except OSError:
            pytest.skip("port 4567 is in use on this machine already")
        s.listen(1)
        assert not port_free(4567)
        rep = px4_doctor(make_build(tmp_path / "b"), instance=7)
        assert not rep["ports"]["simulator"]["free"] and not rep["ok"]
    rep = px4_doctor(tmp_path / "missing")
    assert not rep["found"] and "PX4_SITL" in rep["error"]
    with pytest.raises(ValueError):
        instance_ports(12)
