"""Property-based tests of the readers that take files from users (issue #20).

Each reader is fed arbitrary bytes or text and structured-but-corrupted inputs (a valid file
truncated, a field replaced, an unknown key added). The property: the call returns, or raises the
module's declared error class (a ``ValueError`` subclass) with a message; never any other
exception, and within the per-example deadline. Where a reader returns, what it returns is
checked against what was written (round trips, frame numbers in file order).
"""

from __future__ import annotations

import copy
import csv
import io
import math
import os
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from harness.logs.captures import CaptureError, read_adc_frames, read_point_clouds
from harness.logs.fieldlog import FIELD_MAP_KEYS, read_field_map
from harness.logs.reader import FlightLogReader, LogWarning
from harness.logs.schema import LogError
from harness.sweeps.spec import SweepFileError, load_sweep
from radar_emulator.dca1000 import Dca1000Error, DcaLayout, frames_to_words, open_dca1000, read_dca1000
from radar_emulator.scatterers import SceneScatterers
from radar_emulator.scene import SceneError, load_scene, parse_scene
from uavsar.radar_config import iwr1843
from uavsar.ticfg import TiCfgError, load_ti_cfg, parse_ti_cfg

REPO = Path(__file__).resolve().parents[1]

N_EXAMPLES = int(os.environ.get("UAVSAR_PROPERTY_EXAMPLES", "60"))
"""Examples per property (``UAVSAR_PROPERTY_EXAMPLES=2000`` for a deeper hunt; 60 keeps the file
under a minute on a 2-core machine)."""

PROPS = settings(
    max_examples=N_EXAMPLES,
    deadline=3000,  # ms per example: generous for a loaded 2-core machine, yet a hang fails
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
FEW = settings(PROPS, max_examples=max(1, N_EXAMPLES // 2))


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder the examples overwrite (function-scoped tmp_path does not mix with @given)."""
    return tmp_path_factory.mktemp("readers")


def _expect(fn, error: type[ValueError]):
    """``fn()``, or None when it raises ``error`` with a non-empty one-line-ish message."""
    try:
        return fn()
    except error as e:
        assert str(e).strip(), f"{type(e).__name__} without a message"
        assert len(str(e)) < 2000, f"message of {len(str(e))} characters"
        return None


# ----------------------------------------------------------------------------------------------
# DCA1000 raw ADC
# ----------------------------------------------------------------------------------------------
shapes = st.tuples(st.integers(1, 3), st.sampled_from([1, 2, 4]), st.integers(1, 5))
# C V S >= 2: with one sample a frame, the writer's 4-byte pad of an odd stream is a whole frame
# (docs/dca1000.md); no radar has such a frame.
shapes2 = shapes.filter(lambda s: math.prod(s) >= 2)


@PROPS
@given(data=st.binary(max_size=600), shape=shapes, layout=st.sampled_from(list(DcaLayout)),
       n_frames=st.one_of(st.none(), st.integers(-2, 6)))
def test_dca1000_any_bytes(work, data, shape, layout, n_frames):
    p = work / "adc.bin"
    p.write_bytes(data)
    out = _expect(lambda: read_dca1000(p, shape, layout, n_frames=n_frames, n_rx=1), Dca1000Error)
    if out is not None:
        assert out.shape[1:] == shape and out.dtype == np.complex64
        assert 4 * out.shape[0] * math.prod(shape) <= len(data)


@PROPS
@given(shape=shapes2, layout=st.sampled_from(list(DcaLayout)), n=st.integers(1, 4), seed=st.integers(0, 2**32 - 1),
       cut=st.integers(-40, 40))
def test_dca1000_written_then_cut_or_grown(work, shape, layout, n, seed, cut):
    """A capture written by us, then truncated or extended by ``cut`` bytes: read back exactly
    when untouched, refused (with the bytes found) when no longer whole frames."""
    rng = np.random.default_rng(seed)
    frames = (rng.integers(-32768, 32768, (n, *shape)) + 1j * rng.integers(-32768, 32768, (n, *shape))).astype(np.complex64)
    words, _ = frames_to_words(frames, layout, n_rx=1)
    data = words.tobytes()
    data = data[: len(data) + cut] if cut < 0 else data + bytes(rng.integers(0, 256, cut, dtype=np.uint8))
    p = work / "cut.bin"
    p.write_bytes(data)
    cap = _expect(lambda: open_dca1000(p, shape, layout, n_rx=1), Dca1000Error)
    if cut == 0:
        np.testing.assert_array_equal(np.stack(list(cap)), frames)
    elif cap is not None:  # grown or cut by whole frames: the frames that are there, in order
        k = min(cap.n_frames, n)
        np.testing.assert_array_equal(np.stack(list(cap))[:k], frames[:k])


@FEW
@given(data=st.binary(max_size=400), suffix=st.sampled_from([".bin", ".npy", ".npz"]))
def test_adc_capture_any_bytes(work, data, suffix):
    p = work / f"capture{suffix}"
    p.write_bytes(data)
    frames = _expect(lambda: list(read_adc_frames(p, iwr1843())), CaptureError)
    assert frames is None or all(f.ndim == 3 for f in frames)


# ----------------------------------------------------------------------------------------------
# NumPy archives: ADC and point clouds
# ----------------------------------------------------------------------------------------------
array_shapes = hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=6)
any_arrays = st.one_of(
    hnp.arrays(dtype=st.one_of(hnp.scalar_dtypes(), hnp.byte_string_dtypes(), hnp.unicode_string_dtypes()),
               shape=array_shapes),
    hnp.arrays(dtype=np.dtype(object), shape=array_shapes,  # pickled by np.savez: must be refused
               elements=st.one_of(st.none(), st.integers(), st.text(max_size=4))),
)


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # pickles object arrays (allow_pickle defaults to True when saving)
    return buf.getvalue()


@PROPS
@given(arrays=st.dictionaries(st.sampled_from(["frame_0", "frame_1", "f2", "t_s", "adc_CVS", "x10"]), any_arrays,
                              max_size=4),
       cut=st.one_of(st.none(), st.integers(0, 2000)))
def test_npz_random_arrays(work, arrays, cut):
    data = _npz_bytes(arrays)
    data = data if cut is None else data[:cut]
    p = work / "pc.npz"
    p.write_bytes(data)
    clouds = _expect(lambda: list(read_point_clouds(p)), CaptureError)
    if clouds is not None:
        assert cut is None or cut >= len(_npz_bytes(arrays))  # a cut archive never reads as whole
        assert all(isinstance(c.points, np.ndarray) and c.points.dtype.kind in "iuf" for c in clouds)
    adc = _expect(lambda: list(read_adc_frames(p, iwr1843())), CaptureError)
    assert adc is None or all(f.ndim == 3 for f in adc)


@PROPS
@given(data=st.one_of(st.just(b""), st.binary(max_size=300), st.binary(max_size=300).map(lambda b: b"PK\x03\x04" + b)))
def test_npz_zero_and_random_bytes(work, data):
    p = work / "raw.npz"
    p.write_bytes(data)
    assert _expect(lambda: list(read_point_clouds(p)), CaptureError) is None or data  # zero bytes never reads
    _expect(lambda: list(read_adc_frames(p, iwr1843())), CaptureError)


def test_npz_refusals_are_clear(tmp_path):
    (tmp_path / "zero.npz").write_bytes(b"")
    with pytest.raises(CaptureError, match=r"zero.npz: not an NPZ \(zip\) archive \(0 bytes"):
        read_point_clouds(tmp_path / "zero.npz")
    np.savez(tmp_path / "obj.npz", frame_0=np.array([{"a": 1}], dtype=object))
    with pytest.raises(CaptureError, match="obj.npz: frame_0: holds Python objects"):
        list(read_point_clouds(tmp_path / "obj.npz"))
    with zipfile.ZipFile(tmp_path / "other.npz", "w") as zf:
        zf.writestr("notes.txt", "hello")
    with pytest.raises(CaptureError, match="'notes.txt' is not a .npy array"):
        read_point_clouds(tmp_path / "other.npz")


# ----------------------------------------------------------------------------------------------
# CSV point clouds
# ----------------------------------------------------------------------------------------------
cells = st.one_of(
    st.integers(-3, 40).map(str),
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr),
    st.sampled_from(["", " ", "nan", "inf", "1,5", '"2"', "abc", "1e999", "0x10", "\u00e9"]),
    st.text(max_size=6),
)
headers = st.one_of(
    st.just(["frame", "t_s", "x", "y", "z", "v", "snr"]),
    st.just(["frame", "t_s", "x", "y", "z", "v"]),
    st.permutations(["frame", "t_s", "x", "y", "z", "v", "snr", "extra"]),
    st.lists(st.sampled_from(["frame", "t_s", "x", "y", "z", "v", "snr", "FRAME", " x ", ""]), max_size=9),
)


@PROPS
@given(header=headers, rows=st.lists(st.lists(cells, min_size=5, max_size=9), max_size=25),
       quoting=st.sampled_from([csv.QUOTE_MINIMAL, csv.QUOTE_ALL]))
def test_csv_structured_but_corrupted(work, header, rows, quoting):
    buf = io.StringIO()
    w = csv.writer(buf, quoting=quoting)
    w.writerow(header)
    w.writerows(rows)
    p = work / "pc.csv"
    p.write_text(buf.getvalue(), encoding="utf-8")
    frames = _expect(lambda: list(read_point_clouds(p)), CaptureError)
    if frames:
        nums = [f.frame for f in frames]
        assert nums == sorted(set(nums)), "frames are distinct and in file order"
        assert sum(len(f.points) for f in frames) == len(rows)
        assert all(math.isfinite(f.t_s) for f in frames)


@PROPS
@given(text=st.text(max_size=400))
def test_csv_any_text(work, text):
    p = work / "any.csv"
    p.write_text("frame,t_s,x,y,z,v\n" + text, encoding="utf-8")
    _expect(lambda: list(read_point_clouds(p)), CaptureError)
    p.write_bytes(text.encode("utf-8", "surrogatepass")[:300] + b"\xff\xfe")
    _expect(lambda: list(read_point_clouds(p)), CaptureError)


@PROPS
@given(frames=st.dictionaries(st.integers(0, 10**6), st.integers(1, 5), min_size=1, max_size=8),
       seed=st.integers(0, 2**32 - 1), quote_all=st.booleans())
def test_csv_round_trip_keeps_the_files_frame_numbers(work, frames, seed, quote_all):
    rng = np.random.default_rng(seed)
    buf = io.StringIO()
    w = csv.writer(buf, quoting=csv.QUOTE_ALL if quote_all else csv.QUOTE_MINIMAL)
    w.writerow(["frame", "t_s", "x", "y", "z", "v", "snr"])
    want = {}
    for k in sorted(frames):
        pts = rng.normal(size=(frames[k], 5))
        want[k] = pts
        w.writerows([[k, 0.1 * k, *map(repr, row)] for row in pts.tolist()])
    p = work / "rt.csv"
    p.write_text(buf.getvalue())
    got = list(read_point_clouds(p))
    assert [f.frame for f in got] == sorted(frames)
    for f in got:
        np.testing.assert_array_equal(f.points, want[f.frame])
        assert f.t_s == pytest.approx(0.1 * f.frame)


def test_csv_refusals_name_the_line(tmp_path):
    p = tmp_path / "pc.csv"
    cases = {
        "frame,t_s,x,y,z,v\n0,0,1,0,0,0.1\n,0,1,0,0,0.1\n": r"line 3: frame cell empty",
        "frame,t_s,x,y,z,v\n0,0,1,0,0,0.1\n1,0,1,0,0,0.1\n0,0,1,0,0,0.1\n": r"line 4: frame 0 after frame 1",
        "frame,t_s,x,y,z,v\n0,0,1,,0,0.1\n": r"line 2: column 'y' empty",
        'frame,t_s,x,y,z,v\n0,0,"1,5",0,0,0.1\n': r"line 2: column 'x' '1,5' is not a number",
        "frame,t_s,x,y,z,v\n0,0,1,0,0\n": r"line 2: 5 fields, the header has 6",
        "frame,t_s,x,y,z,v\n0,nan,1,0,0,0.1\n": r"line 2: t_s nan of frame 0 is not finite",
        "frame,t_s,x,y,z,v\n2.5,0,1,0,0,0.1\n": r"line 2: frame cell '2.5' is not an integer",
    }
    for text, match in cases.items():
        p.write_text(text)
        with pytest.raises(CaptureError, match=match):
            list(read_point_clouds(p))
    p.write_text("frame,t_s,x,y,z,v\n" + "x" * 70_000 + "\n")
    with pytest.raises(CaptureError, match="line 2 is longer than"):
        list(read_point_clouds(p))


# ----------------------------------------------------------------------------------------------
# TI mmWave SDK .cfg
# ----------------------------------------------------------------------------------------------
ODS_LINES = [
    "sensorStop", "channelCfg 15 7 0", "profileCfg 0 60 200 7 45 0 0 80 1 63 2100 0 0 30",
    "chirpCfg 0 0 0 0 0 0 0 1", "chirpCfg 1 1 0 0 0 0 0 2", "chirpCfg 2 2 0 0 0 0 0 4",
    "frameCfg 0 2 100 0 100 1 0", "sensorStart",
]
tokens = st.one_of(st.sampled_from(["nan", "inf", "-inf", "1e400", "-1", "0", "0.5", "511", "512", "255", "256",
                                    "1e18", "x", "%", "3", "4096", "4097"]),
                   st.integers(-10, 10**6).map(str), st.floats().map(repr))


@PROPS
@given(line=st.integers(1, 6), field=st.integers(1, 14), token=tokens, drop=st.booleans())
def test_ticfg_one_field_corrupted(line, field, token, drop):
    lines = list(ODS_LINES)
    parts = lines[line].split()
    if field < len(parts):
        parts[field] = token
    lines[line] = " ".join(parts[:-1] if drop else parts)
    radar = _expect(lambda: parse_ti_cfg("\n".join(lines)), TiCfgError)
    if radar is not None:
        assert all(math.isfinite(v) for v in (radar.chirp.chirp_period_s, radar.frame.frame_period_s,
                                                radar.chirp.wavelength_m))
        assert 1 <= radar.frame.n_loops <= 255 and 2 <= radar.chirp.n_samples <= 4096


@PROPS
@given(text=st.one_of(st.text(max_size=300),
                      st.lists(st.tuples(st.sampled_from(["profileCfg", "chirpCfg", "frameCfg", "channelCfg", "foo"]),
                                         st.lists(tokens, max_size=15)), max_size=8)
                      .map(lambda ls: "\n".join(" ".join([c, *a]) for c, a in ls))))
def test_ticfg_any_text(work, text):
    _expect(lambda: parse_ti_cfg(text), TiCfgError)
    p = work / "any.cfg"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    _expect(lambda: load_ti_cfg(p), TiCfgError)


# ----------------------------------------------------------------------------------------------
# YAML: scenes, sweeps, field maps
# ----------------------------------------------------------------------------------------------
yaml_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**400), 10**400), st.floats(), st.text(max_size=8),
    st.sampled_from(["lab", "drywall", "flu", "frd", "record", "header", "ping_pong", "/ti_mmwave/radar_scan_pcl"]),
)
yaml_values = st.recursive(yaml_scalars, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                                st.dictionaries(st.text(max_size=6), kids, max_size=4)),
                           max_leaves=12)

LAB = yaml.safe_load((REPO / "radar_emulator" / "scenes" / "lab.yaml").read_text())


def _paths(doc, prefix=()):
    """Every (path, value) inside a nested dict/list document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


def _mutate(doc, data):
    """A copy of ``doc`` with one value replaced, one key added or one key removed."""
    doc = copy.deepcopy(doc)
    paths = [p for p, _ in _paths(doc) if p]
    path = data.draw(st.sampled_from(paths))
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    action = data.draw(st.sampled_from(["replace", "add", "remove"]))
    if action == "replace":
        parent[path[-1]] = data.draw(yaml_values)
    elif action == "add" and isinstance(parent, dict):
        parent[data.draw(st.text(min_size=1, max_size=8))] = data.draw(yaml_values)
    elif isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent.pop(path[-1])
    return doc


@PROPS
@given(data=st.data())
def test_scene_lab_corrupted(data):
    doc = _mutate(LAB, data)
    scene = _expect(lambda: parse_scene(doc, label="lab.yaml"), SceneError)
    if scene is not None:  # sample it coarsely: a scene that loads must also sample, or refuse
        _expect(lambda: SceneScatterers(scene, np.random.default_rng(0), spacing_m=1.0), SceneError)


@PROPS
@given(doc=st.one_of(yaml_values, st.dictionaries(st.sampled_from(["name", "walls", "boxes", "cylinders", "reflectors",
                                                                     "movers", "floor", "materials", "start", "x"]),
                                                   yaml_values, max_size=5)))
def test_scene_random_documents(doc):
    _expect(lambda: parse_scene(doc, label="any.yaml"), SceneError)


@PROPS
@given(text=st.one_of(st.text(max_size=300), yaml_values.map(lambda d: yaml.safe_dump(d, allow_unicode=True))))
def test_scene_any_yaml_text(work, text):
    p = work / "scene.yaml"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    _expect(lambda: load_scene(p), SceneError)


def test_scene_limits_named(tmp_path):
    p = tmp_path / "wall.yaml"
    p.write_text("walls:\n  - {p0_xy: [0, 0], p1_xy: [600, 0], height_m: 3}\n")
    with pytest.raises(SceneError, match=r"wall.yaml: walls\[0\]: .*600.* exceeds 200 m \(MAX_OBJECT_SIZE_M\)"):
        load_scene(p)
    p.write_text("walls:\n  - {p0_xy: [0, 0], p1_xy: [60000, 0], height_m: 3}\n")
    with pytest.raises(SceneError, match=r"walls\[0\]: p1_xy\[0\] = 60000.0 m is farther than 1000 m"):
        load_scene(p)
    p.write_text("boxes:\n  - {center_xyz: [0, 0, 0], size_xyz: [1, 1, .nan]}\n")
    with pytest.raises(SceneError, match=r"boxes\[0\].size_xyz\[2\]: expected a finite number"):
        load_scene(p)
    p.write_text("boxes:\n  - {center_xyz: [0, 0, 0], size_xyz: [1, 1, 1], colour: red}\n")
    with pytest.raises(SceneError, match=r"boxes\[0\]: unknown key 'colour'"):
        load_scene(p)
    many = "".join(f"  - {{center_xyz: [{i % 100}, {i // 100}, 0], size_xyz: [150, 150, 150]}}\n" for i in range(60))
    p.write_text("boxes:\n" + many)
    with pytest.raises(SceneError, match="MAX_SURFACE_SCATTERERS"):
        SceneScatterers(load_scene(p), np.random.default_rng(0))


TINY_SWEEP = {"mission": "hover", "seeds": [0, 1], "vary": {"mission.hold_s": [1.0, 2.0]}, "deadline_s": 60}
SWEEP_KEYS = ["name", "mission", "backend", "aiding", "px4_path", "scene", "seeds", "fixed", "vary", "runs",
              "deadline_s", "max_rtf", "flight_log", "images", "figures", "bands"]  # docs/sweeps.md
sweep_keys = st.sampled_from([*SWEEP_KEYS, "mission.hold_s", "seed", "unknown"])


@PROPS
@given(data=st.data())
def test_sweep_corrupted(work, data):
    if data.draw(st.booleans()):
        doc = _mutate(TINY_SWEEP, data)
    else:
        doc = data.draw(st.dictionaries(sweep_keys, yaml_values, max_size=5))
    p = work / "sweep.yaml"
    p.write_text(yaml.safe_dump(doc, allow_unicode=True))
    spec = _expect(lambda: load_sweep(p), SweepFileError)
    if spec is not None:
        assert 1 <= len(spec.runs()) <= 10_000


@FEW
@given(text=st.text(max_size=300))
def test_sweep_any_text(work, text):
    p = work / "any_sweep.yaml"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    _expect(lambda: load_sweep(p), SweepFileError)


def test_sweep_counts_runs_before_building_them(tmp_path):
    p = tmp_path / "huge.yaml"
    p.write_text("mission: hover\nseeds: 1000000000\n")
    with pytest.raises(SweepFileError, match=r"seeds: a count of seeds must be in 1..10000 \(MAX_RUNS\)"):
        load_sweep(p)
    p.write_text("mission: hover\nseeds: 200\nvary: {mission.hold_s: [" + ", ".join(str(i + 1) for i in range(100)) + "]}\n")
    with pytest.raises(SweepFileError, match=r"200 seeds make more than 10000 runs"):
        load_sweep(p)


CALIB = {"topic_imu": "/imu", "topic_radar_scan": "/radar", "l_b_r_x": 0.03, "l_b_r_y": 0.03, "l_b_r_z": -0.06,
         "q_b_r_x": 0.0, "q_b_r_y": 0.0, "q_b_r_z": 0.0, "q_b_r_w": 1.0, "radar_frame_ms": 18.5, "radar_rate": 10}


@PROPS
@given(data=st.data())
def test_field_map_corrupted(work, data):
    if data.draw(st.booleans()):
        doc = _mutate(CALIB, data)
    else:
        doc = data.draw(st.dictionaries(st.sampled_from([*FIELD_MAP_KEYS, "extra"]), yaml_values, max_size=8))
    p = work / "map.yaml"
    p.write_text(yaml.safe_dump(doc, allow_unicode=True))
    fmap = _expect(lambda: read_field_map(p), LogError)
    if fmap is not None:
        assert np.all(np.isfinite(fmap.p_BR_m)) and np.allclose(fmap.R_BR @ fmap.R_BR.T, np.eye(3), atol=1e-6)


@FEW
@given(text=st.text(max_size=300))
def test_field_map_any_text(work, text):
    p = work / "any_map.yaml"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    _expect(lambda: read_field_map(p), LogError)


def test_field_map_unknown_key_refused(tmp_path):
    p = tmp_path / "map.yaml"
    p.write_text(yaml.safe_dump({**CALIB, "imu_axis": "frd"}))
    with pytest.raises(LogError, match="map.yaml: unknown key 'imu_axis'"):
        read_field_map(p)


# ----------------------------------------------------------------------------------------------
# logs: MCAP files and bags, empty or cut
# ----------------------------------------------------------------------------------------------
@FEW
@given(data=st.one_of(st.binary(max_size=300), st.binary(max_size=300).map(lambda b: b"\x89MCAP0\r\n" + b)))
def test_mcap_any_bytes(work, data):
    """Our MCAP reader: no magic is a LogError; damage after it is read up to the damage and warned."""
    p = work / "log.mcap"
    p.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        reader = _expect(lambda: FlightLogReader(p), LogError)
    assert (reader is None) == (not data.startswith(b"\x89MCAP0\r\n"))
    if reader is not None:
        assert reader.issues.truncated or reader.issues.n_messages >= 0


@FEW
@given(cut=st.integers(0, 4_039_331))
def test_real_bag_cut_anywhere(work, realdata, cut):
    """The real ROS 1 bag cut at any byte: refused as a CaptureError naming the file."""
    src = realdata / "ti_mmwave_rospkg_demo" / "demo_ti_mmwave_rospkg_format.bag"
    p = work / "cut.bag"
    with open(src, "rb") as f:
        p.write_bytes(f.read(cut))
    with pytest.raises(CaptureError, match="cut.bag: cannot read bag"):
        list(read_point_clouds(p))
