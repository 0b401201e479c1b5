"""Parse TI mmWave SDK ``.cfg`` files (the CLI commands sent to the demo firmware) into a `RadarConfig`.

Commands read (field order of the mmWave SDK 3.x user guide; ``%`` starts a comment):

- ``channelCfg <rxChannelEn> <txChannelEn> <cascading>`` (bit masks)
- ``profileCfg <profileId> <startFreq GHz> <idleTime us> <adcStartTime us> <rampEndTime us>
  <txOutPower> <txPhaseShifter> <freqSlopeConst MHz/us> <txStartTime us> <numAdcSamples>
  <digOutSampleRate ksps> <hpfCornerFreq1> <hpfCornerFreq2> <rxGain dB>``
- ``chirpCfg <startIdx> <endIdx> <profileId> <startFreqVar MHz> <freqSlopeVar KHz/us>
  <idleTimeVar us> <adcStartTimeVar us> <txEnable mask>``
- ``frameCfg <chirpStartIdx> <chirpEndIdx> <numLoops> <numFrames> <framePeriodicity ms>
  <triggerSelect> <frameTriggerDelay ms>``

Other commands are ignored. The TX firing order is that of the chirps ``chirpStartIdx ..
chirpEndIdx`` of ``frameCfg``, each chirp firing the TX of its ``txEnable`` mask (one TX per chirp:
TDM-MIMO; BPM with several TX per chirp is rejected). A ``.cfg`` holds no antenna geometry: it is
taken from ``base`` (a preset) when the TX and RX counts match, else a uniform linear array
(RX at lambda/2 along y, TX ``n_rx lambda/2`` apart) is assumed and said in the name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavsar.radar_config import AntennaArray, ChirpConfig, FrameConfig, RadarConfig, RadarConfigError

__all__ = ["MAX_ADC_SAMPLES", "MAX_CFG_BYTES", "MAX_CHIRP_INDEX", "MAX_LOOPS", "TiCfgError", "load_ti_cfg", "parse_ti_cfg"]


class TiCfgError(ValueError):
    """A ``.cfg`` that cannot be turned into a radar configuration; the message names the line."""


_N_FIELDS = {"profileCfg": 14, "chirpCfg": 8, "frameCfg": 7, "channelCfg": 2}

MAX_CFG_BYTES = 1 * 2**20
"""Largest ``.cfg`` read [bytes] (1 MiB); the SDK's profiles are 1-3 KiB of commands."""

MAX_CHIRP_INDEX = 511
"""Largest chirp index of ``chirpCfg`` / ``frameCfg``: the devices' chirp RAM holds 512 chirp
definitions (indices 0-511, mmWave SDK user guide, chirpCfg)."""

MAX_LOOPS = 255
"""Most chirp loops of ``frameCfg`` (numLoops 1-255 in the mmWave SDK user guide)."""

MAX_ADC_SAMPLES = 4096
"""Most ADC samples per chirp (``numAdcSamples``). The xWR1xxx / xWR6xxx ADC buffers hold far fewer
complex samples per RX; the bound keeps the frame a ``.cfg`` can describe (loops x chirps x RX x
samples) within what a reader can hold."""

# Fields that must be integers: command -> {index: (name, low, high)}
_INT_FIELDS: dict[str, dict[int, tuple[str, int, int]]] = {
    "profileCfg": {0: ("profileId", 0, 255), 9: ("numAdcSamples", 2, MAX_ADC_SAMPLES)},
    "chirpCfg": {0: ("startIdx", 0, MAX_CHIRP_INDEX), 1: ("endIdx", 0, MAX_CHIRP_INDEX),
                 2: ("profileId", 0, 255), 7: ("txEnable", 0, 255)},
    "frameCfg": {0: ("chirpStartIdx", 0, MAX_CHIRP_INDEX), 1: ("chirpEndIdx", 0, MAX_CHIRP_INDEX),
                 2: ("numLoops", 1, MAX_LOOPS)},
    "channelCfg": {0: ("rxChannelEn", 0, 255), 1: ("txChannelEn", 0, 255)},
}


@dataclass(frozen=True)
class _Line:
    number: int
    text: str
    args: tuple[float, ...]


def _parse_lines(text: str, source: str) -> dict[str, list[_Line]]:
    cmds: dict[str, list[_Line]] = {}
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("%", 1)[0].strip()
        if not line:
            continue
        name, *fields = line.split()
        if name not in _N_FIELDS:
            continue
        text = raw.strip() if len(raw) <= 200 else raw.strip()[:197] + "..."
        if len(fields) < _N_FIELDS[name]:
            raise TiCfgError(f"{source}:{i}: {name} needs {_N_FIELDS[name]} fields, got {len(fields)}: {text!r}")
        try:
            args = tuple(float(f) for f in fields)
        except ValueError:
            raise TiCfgError(f"{source}:{i}: {name} has a non-numeric field: {text!r}") from None
        bad = [k + 1 for k, a in enumerate(args) if not math.isfinite(a)]
        if bad:
            raise TiCfgError(f"{source}:{i}: {name} field {bad[0]} is {fields[bad[0] - 1][:20]!r}, not a finite number: {text!r}")
        for k, (field, lo, hi) in _INT_FIELDS[name].items():
            a = args[k]
            if not (a.is_integer() and lo <= a <= hi):
                raise TiCfgError(f"{source}:{i}: {name} {field} (field {k + 1}) must be an integer in "
                                 f"{lo}..{hi}, got {fields[k][:20]!r}: {text!r}")
        cmds.setdefault(name, []).append(_Line(i, text, args))
    return cmds


def _bits(mask: int) -> list[int]:
    return [b for b in range(8) if mask >> b & 1]


def _one(cmds, name: str, source: str) -> _Line:
    if name not in cmds:
        raise TiCfgError(f"{source}: no {name} command")
    return cmds[name][-1]


def parse_ti_cfg(text: str, *, base: RadarConfig | None = None, source: str = "<cfg>") -> RadarConfig:
    """Build a `RadarConfig` from the text of a TI mmWave SDK ``.cfg``.

    Units: startFreq GHz, idle/adcStart/rampEnd us, freqSlopeConst MHz/us (1 MHz/us = 1e12 Hz/s),
    digOutSampleRate ksps (complex samples), framePeriodicity ms. Raises `TiCfgError`.
    """
    cmds = _parse_lines(text, source)
    prof = _one(cmds, "profileCfg", source)
    frame = _one(cmds, "frameCfg", source)
    p = prof.args
    where = f"{source}:{prof.number}"
    try:
        chirp = ChirpConfig(
            start_freq_hz=p[1] * 1e9,
            idle_time_s=p[2] / 1e6,
            adc_start_time_s=p[3] / 1e6,
            ramp_end_time_s=p[4] / 1e6,
            slope_hz_per_s=p[7] * 1e12,
            n_samples=int(p[9]),
            sample_rate_hz=p[10] * 1e3,
        )
    except RadarConfigError as e:
        raise TiCfgError(f"{where}: profileCfg: {e}: {prof.text!r}") from None
    profile_id = int(p[0])

    f = frame.args
    start_idx, end_idx, n_loops = int(f[0]), int(f[1]), int(f[2])
    if end_idx < start_idx:
        raise TiCfgError(f"{source}:{frame.number}: frameCfg chirpEndIdx {end_idx} < chirpStartIdx {start_idx}")
    tx_by_chirp: dict[int, int] = {}
    for c in cmds.get("chirpCfg", []):
        a = c.args
        if int(a[2]) != profile_id:
            continue
        tx = _bits(int(a[7]))
        if len(tx) != 1:
            raise TiCfgError(f"{source}:{c.number}: chirpCfg txEnable {int(a[7])} fires {len(tx)} TX; only TDM (one TX per chirp) is supported")
        for idx in range(int(a[0]), int(a[1]) + 1):
            tx_by_chirp[idx] = tx[0]
    missing = [i for i in range(start_idx, end_idx + 1) if i not in tx_by_chirp]
    if missing:
        raise TiCfgError(f"{source}:{frame.number}: frameCfg uses chirps {missing} that no chirpCfg of profile {profile_id} defines")
    tx_order = [tx_by_chirp[i] for i in range(start_idx, end_idx + 1)]
    if len(set(tx_order)) != len(tx_order):
        raise TiCfgError(f"{source}:{frame.number}: chirps {start_idx}..{end_idx} fire a TX twice: {tx_order}")

    if "channelCfg" in cmds:
        ch = cmds["channelCfg"][-1]
        n_rx = len(_bits(int(ch.args[0])))
        tx_mask = int(ch.args[1])
        if n_rx < 1:
            raise TiCfgError(f"{source}:{ch.number}: channelCfg enables no RX: {ch.text!r}")
        off = [t for t in tx_order if not tx_mask >> t & 1]
        if off:
            raise TiCfgError(f"{source}:{ch.number}: chirps fire TX {off} that channelCfg does not enable")
    else:
        n_rx = 4
    n_tx = len(tx_order)

    if base is not None and base.array.n_tx == n_tx and base.array.n_rx == n_rx:
        array, name, rf = base.array, f"{base.name} ({source})", base.rf
    else:
        half = chirp.wavelength_m / 2
        rx = np.zeros((n_rx, 3))
        rx[:, 1] = np.arange(n_rx) * half
        txp = np.zeros((n_tx, 3))
        txp[:, 1] = np.arange(n_tx) * n_rx * half
        array = AntennaArray(txp, rx)
        name = f"TI cfg {source} (assumed ULA)"
        rf = base.rf if base is not None else None
    try:
        frame_cfg = FrameConfig(n_loops=n_loops, frame_period_s=f[4] / 1e3)
        kwargs = {} if rf is None else {"rf": rf}
        return RadarConfig(name, chirp, frame_cfg, array, **kwargs)
    except RadarConfigError as e:
        raise TiCfgError(f"{source}:{frame.number}: frameCfg: {e}: {frame.text!r}") from None


def load_ti_cfg(path: str | Path, *, base: RadarConfig | None = None) -> RadarConfig:
    """Read and parse a ``.cfg`` file (see `parse_ti_cfg`)."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_CFG_BYTES:
            raise TiCfgError(f"{p}: {size} bytes, over the limit of {MAX_CFG_BYTES} (MAX_CFG_BYTES): not a TI .cfg")
        text = p.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise TiCfgError(f"cannot read TI cfg {p}: {e}") from None
    return parse_ti_cfg(text, base=base, source=str(p))
