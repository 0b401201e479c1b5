"""A radar in a scene: visible scatterers at the frame's pose, then the ADC cube (and point cloud).

``RadarEmulator`` holds the scene's scatterers, one radar preset and its impairments; each call
renders one frame from the radar's true per-chirp poses.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from radar_emulator.adc import AdcFrame, EmulatorError, Impairments, PoseFn, synthesize_adc
from radar_emulator.range_domain import RangeFrame, RangeSynthesis, synthesize_range
from uavsar.radar_config import RadarConfig


class Domain(str, Enum):
    """What a frame is made as: the ADC samples (the oracle, and what DCA1000 files hold) or
    directly the range spectra (``radar_emulator.range_domain``), for consumers that start with a
    range FFT."""

    SAMPLES = "samples"
    RANGE = "range"


_RANGE_DEFAULT = RangeSynthesis()


@dataclass(frozen=True)
class EmulatorParams:
    """What the emulator keeps of a scene for one frame."""

    max_scatterers: int = 2000
    max_range_m: float | None = None
    """Default: the radar's maximum range."""
    az_half_fov_deg: float = 75.0
    el_half_fov_deg: float = 60.0
    refresh_frames: int = 1
    """Recompute the visible set (visibility, occlusion, RCS) every this many frames; in between the
    same scatterers are re-rendered from the new poses (positions, phases, path loss and antenna
    gain are exact per chirp; only occlusion and the incidence-dependent RCS are held)."""
    refresh_move_m: float = 0.25
    """...or sooner, when the radar has moved this far since the last visibility query."""
    refresh_turn_deg: float = 5.0
    """...or turned this far."""

    def __post_init__(self) -> None:
        if self.max_scatterers < 1:
            raise EmulatorError(f"max_scatterers must be >= 1, got {self.max_scatterers}")
        if self.refresh_frames < 1:
            raise EmulatorError(f"refresh_frames must be >= 1, got {self.refresh_frames}")


class RadarEmulator:
    """Renders frames of one radar in one scene.

    Parameters
    ----------
    radar : the radar preset.
    scatterers : a ``radar_emulator.scatterers.SceneScatterers`` built once for the scene (its
        scatterers keep their positions and phases from frame to frame, which is what makes a
        0.5 s synthetic array coherent).
    rng : noise source for this radar.
    impairments : thermal noise, quantisation, ghosts, phase noise, dropped frames.
    domain : ``Domain.SAMPLES`` (``frame`` returns an ``AdcFrame``) or ``Domain.RANGE`` (a
        ``RangeFrame`` with the range spectra of ``range_synthesis``' window and FFT length).
    """

    def __init__(
        self,
        radar: RadarConfig,
        scatterers,
        rng: np.random.Generator,
        impairments: Impairments = Impairments(),
        params: EmulatorParams = EmulatorParams(),
        domain: Domain | str = Domain.SAMPLES,
        range_synthesis: RangeSynthesis = _RANGE_DEFAULT,
    ) -> None:
        try:
            self.domain = Domain(domain)
        except ValueError:
            raise EmulatorError(f"domain must be one of {[d.value for d in Domain]}, got {domain!r}") from None
        self.range_synthesis = range_synthesis
        self.radar = radar
        self.scatterers = scatterers
        self.rng = rng
        self.impairments = impairments
        self.params = params
        self._cache = None  # (frames since, p_W, R_WR, scatterers)

    def visible(self, pose_fn: PoseFn, t0_s: float):
        """Scatterers seen from the radar's pose at the middle of the frame's chirps."""
        t_mid = t0_s + 0.5 * self.radar.chirp_loop_time_s
        p, R = pose_fn(np.array([t_mid]))
        p_W = np.asarray(p, float).reshape(3)
        R_WR = np.asarray(R, float).reshape(3, 3)
        if not (np.all(np.isfinite(p_W)) and np.all(np.isfinite(R_WR))):
            raise EmulatorError(f"{self.radar.name}: radar pose is not finite at t={t_mid:.6f} s")
        return self.scatterers.visible(
            p_W,
            R_WR,
            t_mid,
            wavelength_m=self.radar.wavelength_m,
            max_range_m=self.params.max_range_m or self.radar.chirp.max_range_m,
            az_half_fov_rad=np.deg2rad(self.params.az_half_fov_deg),
            el_half_fov_rad=np.deg2rad(self.params.el_half_fov_deg),
            max_count=self.params.max_scatterers,
        )

    def _visible_cached(self, pose_fn: PoseFn, t0_s: float):
        t_mid = t0_s + 0.5 * self.radar.chirp_loop_time_s
        p, R = pose_fn(np.array([t_mid]))
        p_W, R_WR = np.asarray(p, float).reshape(3), np.asarray(R, float).reshape(3, 3)
        c = self._cache
        if c is not None and np.all(np.isfinite(p_W)):
            n, p0, R0, t0_cached, scat = c
            turn = np.degrees(np.arccos(np.clip((np.trace(R0.T @ R_WR) - 1) / 2, -1.0, 1.0)))
            if (n < self.params.refresh_frames and np.linalg.norm(p_W - p0) < self.params.refresh_move_m
                    and turn < self.params.refresh_turn_deg and t_mid > t0_cached):
                self._cache = (n + 1, p0, R0, t0_cached, scat)
                # moving scatterers (people) keep walking straight on from where they were seen
                vel = np.asarray(scat.vel_W, float)
                return _Shifted(np.asarray(scat.pos_W, float) + vel * (t_mid - t0_cached), np.asarray(scat.amp, float),
                                vel, np.asarray(scat.phase_rad, float))
        scat = self.visible(pose_fn, t0_s)
        self._cache = (1, p_W, R_WR, t_mid, scat)
        return scat

    def frame(self, pose_fn: PoseFn, t0_s: float) -> AdcFrame | RangeFrame:
        """One frame starting at ``t0_s`` from the radar's poses ``pose_fn``: an ``AdcFrame``, or a
        ``RangeFrame`` in ``Domain.RANGE`` (the same draws of ``rng`` either way)."""
        scat = self._visible_cached(pose_fn, t0_s) if self.params.refresh_frames > 1 else self.visible(pose_fn, t0_s)
        scat = _at_time(scat, t0_s + 0.5 * self.radar.chirp_loop_time_s, t0_s)
        if self.domain is Domain.RANGE:
            return synthesize_range(self.radar, pose_fn, t0_s, scat, self.rng, self.impairments, self.range_synthesis)
        return synthesize_adc(self.radar, pose_fn, t0_s, scat, self.rng, self.impairments)


@dataclass(frozen=True)
class _Shifted:
    pos_W: np.ndarray
    amp: np.ndarray
    vel_W: np.ndarray
    phase_rad: np.ndarray


def _at_time(scat, t_of_pos_s: float, t0_s: float) -> _Shifted:
    """Scatterer positions sampled at ``t_of_pos_s`` moved back to the frame start ``t0_s``."""
    vel = np.asarray(scat.vel_W, float)
    pos = np.asarray(scat.pos_W, float) - vel * (t_of_pos_s - t0_s)
    return _Shifted(pos, np.asarray(scat.amp, float), vel, np.asarray(scat.phase_rad, float))
