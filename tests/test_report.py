"""Report: every figure present when the data has it, JSON valid, and the page renders in headless
Chromium with its figures (Debian package ``chromium``)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harness.autopilots.embedded.consistency import fusion_summary
from harness.replay.report import REPORT_FIGURES, write_report


def _result(rng, n: int = 50) -> dict:
    """A replay result with every section: truth velocity, altitude with truth, SAR, point cloud."""
    t = np.arange(n) * 0.1
    v_t = np.column_stack([np.ones(n), 0.5 * np.ones(n), np.zeros(n)])
    v_r = v_t + rng.normal(0, 0.02, (n, 3))
    h = 2.0 + 0.1 * np.sin(t)
    # the radar-velocity update's timeline: one gated scan among fused ones
    timeline = {"t_s": t.tolist(), "status": ["rejected_gate"] + ["fused"] * (n - 1),
                "innovation": rng.normal(0, 0.02, (n, 3)).tolist(), "innovation_var": np.full((n, 3), 0.02**2).tolist(),
                "nis": rng.chisquare(3, n).tolist()}
    ekf = {"flow_status": {"fused": n}, "t_s": t.tolist(), "p_N_m": np.cumsum(v_t * 0.1, axis=0).tolist(),
           "gyro_bias_B_rad_s": np.zeros((n, 3)).tolist(), "gyro_bias_std_rad_s": np.full((n, 3), 1e-3).tolist(),
           "accel_bias_B_m_s2": np.zeros((n, 3)).tolist(), "accel_bias_std_m_s2": np.full((n, 3), 1e-2).tolist()}
    return {
        "log": "synthetic.mcap", "ekf_backend": "embedded", "source": "flight_log", "n_scans": n, "n_imu": 25 * n,
        "duration_s": float(t[-1]),
        "issues": {"messages": ["duplicated timestamps on /imu: 1 messages"]},
        "velocity": {"t_s": t.tolist(), "v_B_radar_m_s": v_r.tolist(), "v_B_ekf_m_s": v_t.tolist(),
                     "v_B_truth_m_s": v_t.tolist(), "inlier_ratio": rng.uniform(0.6, 1, n).tolist(),
                     "valid": [True] * n},
        "valid_fraction": 1.0, "inlier_ratio_stats": {"n": n, "mean": 0.8, "median": 0.8, "p10": 0.65},
        "velocity_error_stats": {"x": {"n": n, "mean": 0.0, "std": 0.02, "rmse": 0.02, "median_abs": 0.01, "max_abs": 0.05}},
        "ekf": ekf,
        "fusion_timeline": {"radar_velocity": timeline},
        "fusion": fusion_summary({"radar_velocity": timeline}),
        # a second EKF on the same scans (a field log through ekf2 sets the embedded one beside it)
        "embedded": {"ekf": ekf, "fusion_timeline": {"radar_velocity": timeline},
                     "fusion": fusion_summary({"radar_velocity": timeline})},
        "altitude": {"t_s": t.tolist(), "fft_m": (h + rng.uniform(-0.03, 0.03, n)).tolist(),
                     "zoom_m": (h + rng.normal(0, 0.003, n)).tolist(), "truth_m": h.tolist(),
                     "table_ii": {"fft": {"n": n, "rmse": 0.018}, "zoom": {"n": n, "rmse": 0.003}}},
        "sar": {"t_s": t[::5].tolist(), "accepted": [True, False] * 5, "accepted_fraction": 0.5},
        "point_cloud": {"error_m": np.abs(rng.normal(0, 0.05, 200)).tolist(), "table_iii": {"n": 200, "median_abs": 0.03}},
        "nan_value": float("nan"),
    }


def test_all_figures_and_json(tmp_path, rng):
    paths = write_report(_result(rng), tmp_path)
    assert set(REPORT_FIGURES) <= set(paths)
    for name in REPORT_FIGURES:
        assert paths[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads((tmp_path / "report.json").read_text())  # strict JSON: NaN became null
    assert doc["nan_value"] is None and sorted(doc["figures"]) == sorted(REPORT_FIGURES)
    page = (tmp_path / "report.html").read_text()
    assert len(re.findall(r"src='data:image/png;base64,", page)) == len(REPORT_FIGURES)
    assert "Table II" in page and "Table III" in page and "duplicated timestamps" in page
    assert "src='http" not in page and "<script" not in page  # self-contained


def test_sections_only_when_data_has_them(tmp_path, rng):
    r = _result(rng)
    for k in ("altitude", "sar", "point_cloud", "velocity_error_stats", "fusion_timeline", "fusion", "embedded"):
        r.pop(k)
    r["velocity"].pop("v_B_truth_m_s")
    r["ekf"] = {"flow_status": r["ekf"]["flow_status"]}  # no path, no bias states
    paths = write_report(r, tmp_path)
    assert {k for k in paths if k not in ("html", "json")} == {"velocity", "inlier_ratio"}


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow  # ~13 s: two Chromium starts
@pytest.mark.skipif(_chromium() is None, reason="headless Chromium not installed (Debian: apt-get install -y chromium)")
def test_renders_in_headless_chromium(tmp_path, rng):
    write_report(_result(rng), tmp_path)
    args = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}"]
    page = (tmp_path / "report.html").as_uri()
    # the DOM after load: every figure decoded (naturalWidth > 0 is only known to the browser, so a
    # screenshot checks pixels too)
    dom = subprocess.run(args + ["--virtual-time-budget=3000", "--dump-dom", page], capture_output=True, text=True,
                         timeout=60).stdout
    assert dom.count("<img") == len(REPORT_FIGURES) and "Table II" in dom
    import matplotlib.image as mpimg

    def ink(html: Path) -> float:
        """Share of the page's pixels that are not white, as Chromium paints it (decoded figures only exist there)."""
        shot = html.with_suffix(".png")
        subprocess.run(args + ["--virtual-time-budget=3000", "--window-size=1000,3000", f"--screenshot={shot}",
                               html.as_uri()], capture_output=True, timeout=60, check=False)
        img = mpimg.imread(shot)
        assert img.shape[0] >= 2000
        return float((img[..., :3].min(axis=-1) < 0.9).mean())

    # negative control: the same page with every figure's bytes broken, so Chromium paints only text and
    # broken-image boxes. The figures (axes, lines, bands) must add clearly more ink than that; the margin is
    # loose (the real page measures ~0.17 against ~0.03), any decoded figure alone adds more than 0.02.
    broken = tmp_path / "broken.html"
    broken.write_text(re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "data:image/png;base64,AAAA",
                             (tmp_path / "report.html").read_text()))
    real_ink, broken_ink = ink(tmp_path / "report.html"), ink(broken)
    assert real_ink > broken_ink + 0.05, (real_ink, broken_ink)
