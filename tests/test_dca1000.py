"""DCA1000 raw capture layout: round trips, TI's own reading recipe, truncation, saturation."""

from __future__ import annotations

import numpy as np
import pytest

from radar_emulator.dca1000 import (
    Dca1000Error,
    DcaLayout,
    expected_bytes,
    frames_to_words,
    read_dca1000,
    write_dca1000,
)
from uavsar.radar_config import iwr1843, iwr6843_ods


def _random_frames(rng, shape, scale=3000.0):
    re = np.rint(rng.normal(0, scale, shape))
    im = np.rint(rng.normal(0, scale, shape))
    return (re + 1j * im).astype(np.complex64)


@pytest.mark.parametrize("layout", list(DcaLayout))
@pytest.mark.parametrize("make", [iwr1843, iwr6843_ods])
def test_round_trip_exact(tmp_path, rng, layout, make):
    radar = make()
    frames = _random_frames(rng, (3, *radar.adc_shape))
    res = write_dca1000(tmp_path / "adc_data.bin", frames, radar, layout=layout)
    assert res.n_bytes == 3 * 4 * int(np.prod(radar.adc_shape)) == (tmp_path / "adc_data.bin").stat().st_size
    assert res.n_saturated == 0 and res.n_frames == 3
    back = read_dca1000(res.path, radar, layout=layout)
    np.testing.assert_array_equal(back, frames)  # integers: exact


def test_non_interleaved_matches_ti_matlab_recipe(tmp_path, rng):
    """TI's readDCA1000.m (xWR16xx, complex): read int16; for i = 1:4:end take
    LVDS(k) = a(i) + j a(i+2), LVDS(k+1) = a(i+1) + j a(i+3); then each chirp is numRX x numSamples
    consecutive values, RX by RX. Re-done here as a plain loop on the written words."""
    radar = iwr1843()
    frame = _random_frames(rng, radar.adc_shape)
    write_dca1000(tmp_path / "a.bin", frame, radar)
    a = np.fromfile(tmp_path / "a.bin", dtype="<i2").astype(float)
    lvds = np.empty(a.size // 2, complex)
    k = 0
    for i in range(0, a.size, 4):
        lvds[k] = a[i] + 1j * a[i + 2]
        lvds[k + 1] = a[i + 1] + 1j * a[i + 3]
        k += 2
    n_c, n_v, n_s = radar.adc_shape
    chirps = lvds.reshape(n_c * radar.array.n_tx, radar.array.n_rx * n_s)  # one row per chirp
    for c in range(n_c):
        for tx in range(radar.array.n_tx):
            row = chirps[c * radar.array.n_tx + tx]
            for rx in range(radar.array.n_rx):
                np.testing.assert_array_equal(row[rx * n_s : (rx + 1) * n_s], frame[c, tx * radar.array.n_rx + rx])


def test_interleaved_matches_ti_xwr14xx_recipe(tmp_path, rng):
    """TI's xWR14xx recipe: reshape the int16 stream into columns of 2 * numRX words,
    rows 1..numRX are I of RX0..RX3 and rows numRX+1..2 numRX their Q, one column per sample."""
    shape = (2, 8, 6)  # 2 loops, 2 TX x 4 RX, 6 samples
    frame = _random_frames(rng, shape)
    words, _ = frames_to_words(frame[None], DcaLayout.INTERLEAVED, n_rx=4)
    cols = words.astype(float).reshape(-1, 8)  # one sample of the 4 RX per row
    z = cols[:, :4] + 1j * cols[:, 4:]  # (chirps * samples, rx)
    per_chirp = z.reshape(2 * 2, 6, 4)  # (chirp = loop * 2 + tx, sample, rx)
    for c in range(2):
        for tx in range(2):
            for rx in range(4):
                np.testing.assert_array_equal(per_chirp[c * 2 + tx, :, rx], frame[c, tx * 4 + rx])
    (tmp_path / "b.bin").write_bytes(words.tobytes())
    np.testing.assert_array_equal(read_dca1000(tmp_path / "b.bin", shape, DcaLayout.INTERLEAVED, n_rx=4)[0], frame)


def test_truncated_file_error_says_expected_bytes(tmp_path, rng):
    radar = iwr1843()
    res = write_dca1000(tmp_path / "t.bin", _random_frames(rng, (2, *radar.adc_shape)), radar)
    data = res.path.read_bytes()
    res.path.write_bytes(data[:-10])
    per_frame = 4 * 100 * 8 * 90
    with pytest.raises(Dca1000Error, match=f"{per_frame} bytes"):
        read_dca1000(res.path, radar)
    with pytest.raises(Dca1000Error, match=f"truncated, {2 * per_frame - 10} bytes but 2 frame\\(s\\).*need {2 * per_frame} bytes"):
        read_dca1000(res.path, radar, n_frames=2)
    assert read_dca1000(res.path, radar, n_frames=1).shape == (1, *radar.adc_shape)
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(Dca1000Error, match="not a whole number"):
        read_dca1000(tmp_path / "empty.bin", radar)


def test_saturation_counted_and_optional(tmp_path):
    frame = np.zeros((1, 2, 1, 4), np.complex64)
    frame[0, 0, 0, :] = [40000 + 0j, -40000 + 5j, 1 + 50000j, 3 - 2j]
    res = write_dca1000(tmp_path / "s.bin", frame)
    assert res.n_saturated == 3
    back = read_dca1000(tmp_path / "s.bin", (2, 1, 4))
    np.testing.assert_array_equal(back[0, 0, 0], [32767, -32768 + 5j, 1 + 32767j, 3 - 2j])
    with pytest.raises(Dca1000Error, match="outside int16"):
        write_dca1000(tmp_path / "s2.bin", frame, saturate=False)


def test_odd_sample_count_padded(tmp_path, rng):
    frame = _random_frames(rng, (1, 1, 1, 3))
    res = write_dca1000(tmp_path / "o.bin", frame)
    assert res.n_bytes == expected_bytes((1, 1, 3), 1) == 16  # 3 samples + 1 zero pad, 4 bytes each
    np.testing.assert_array_equal(read_dca1000(res.path, (1, 1, 3)), frame)


def test_bad_inputs(tmp_path):
    radar = iwr1843()
    with pytest.raises(Dca1000Error, match="adc_shape"):
        write_dca1000(tmp_path / "x.bin", np.zeros((1, 10, 8, 90), np.complex64), radar)
    with pytest.raises(Dca1000Error, match="no such"):
        read_dca1000(tmp_path / "none.bin", radar)
    (tmp_path / "z.bin").write_bytes(b"\0" * 256)
    with pytest.raises(Dca1000Error, match="n_rx"):
        read_dca1000(tmp_path / "z.bin", (2, 8, 4), DcaLayout.INTERLEAVED)


def test_capture_streams_frame_by_frame(tmp_path):
    """A 6 GB capture (sparse: zeros) is opened and its first frames read without reading the
    rest; memory stays at a frame's worth. read_dca1000 refuses to build the whole cube."""
    import tracemalloc

    from radar_emulator.dca1000 import MAX_IN_MEMORY_BYTES, open_dca1000

    radar = iwr6843_ods()
    per_frame = 4 * int(np.prod(radar.adc_shape))
    n = 6_000_000_000 // per_frame
    path = tmp_path / "big.bin"
    with open(path, "wb") as f:
        f.truncate(n * per_frame)
    cap = open_dca1000(path, radar)
    assert cap.n_frames == len(cap) == n
    tracemalloc.start()
    frames = iter(cap)
    for _ in range(5):
        assert next(frames).shape == radar.adc_shape
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 * per_frame  # a frame's words and its complex64 copy, not the file
    np.testing.assert_array_equal(cap.frame(n - 1), 0)
    with pytest.raises(Dca1000Error, match=f"over the limit of {MAX_IN_MEMORY_BYTES}"):
        read_dca1000(path, radar)


def test_frame_count_limit(tmp_path):
    from radar_emulator.dca1000 import MAX_FRAMES, open_dca1000

    path = tmp_path / "many.bin"
    with open(path, "wb") as f:
        f.truncate(8 * (MAX_FRAMES + 1))  # frames of 2 samples
    with pytest.raises(Dca1000Error, match=rf"{MAX_FRAMES + 1} frames of 8 bytes, over the limit of {MAX_FRAMES}"):
        open_dca1000(path, (1, 1, 2))
    assert open_dca1000(path, (1, 1, 2), n_frames=10).n_frames == 10


def test_frames_straddling_pairs_read_alone(tmp_path, rng):
    """C V S odd (non-interleaved): frame k's first sample shares an I/Q pair with frame k - 1's
    last; each frame read alone equals the whole-stream decoding."""
    from radar_emulator.dca1000 import open_dca1000, words_to_frames

    frames = _random_frames(rng, (5, 1, 3, 3))
    words, _ = frames_to_words(frames)
    (tmp_path / "odd.bin").write_bytes(words.tobytes())
    cap = open_dca1000(tmp_path / "odd.bin", (1, 3, 3))
    for k in (4, 0, 3, 1, 2):
        np.testing.assert_array_equal(cap.frame(k), frames[k])
    np.testing.assert_array_equal(words_to_frames(words, (1, 3, 3)), frames)
