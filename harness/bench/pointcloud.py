"""``uavsar bench pointcloud``: the U-Net's point clouds against the lidar truth on test scenes.

Truth of a scan (the primary keys ``mhd_*_m``, ``chamfer_*_m``) is the issue's ground truth: the
emulated lidar's slice ``-0.25 < z < 0.5`` m inside the radar's field of view (``|az| <= 75``
deg, range <= 12.29 m, `harness.dataset.masks.lidar_slice`), at the lidar's own positions. Two
other truths are reported too: ``*_vs_visible_lidar``, the points of that slice within the mask
radius of a cell the radar lights (`harness.dataset.masks.visible_lidar`: it drops what no
radar-only method can see, such as walls at grazing incidence), and ``*_vs_labels``, the mask
cells the network is trained to produce (on the prediction's own grid an exact hit has distance
0, so a median, MHD, is 0 once half the cells are hit: it cannot tell methods apart).

The baseline without a model thresholds the normalised radar input; its threshold is chosen on
the validation scenes (the one of ``BASELINE_THRESHOLDS`` with the lowest mean Chamfer distance to
the primary truth), never on the test scenes. Scans where either cloud is empty have no distance;
they are counted (``*empty_scans``) and left out of the statistics.

What a mapper needs (issue 23), over all points of all test scans, against the lidar slice:
``phantom_fraction`` (predicted points more than `PHANTOM_M` = 0.5 m from any lidar point: false
obstacles), ``phantom_fraction_1m`` (more than 1 m), ``coverage`` (lidar points within
`COVERAGE_M` = 0.3 m of a predicted point) and ``points_per_scan``; for the model, the threshold
baseline (``baseline_``) and the model-free CFAR detector on the same input (``cfar_``,
`uavsar.pointcloud.detector.cfar_points`, its design false-alarm rate chosen on the validation
scenes from `CFAR_PFAS` by the lowest mean Chamfer distance, as the threshold's).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.bench.timing import time_ms
from harness.dataset.manifest import load_manifest, load_split
from harness.dataset.masks import DatasetError, MaskPreset, visible_lidar
from harness.world.threads import one_core
from uavsar.pointcloud.detector import CFAR_PFAS, cfar_points
from uavsar.pointcloud.infer import PointCloudModel, mask_to_points, threshold_points
from uavsar.pointcloud.metrics import chamfer_distance_m, modified_hausdorff_m

BASELINE_THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
TARGETS = {"mhd_mean_m": 0.19, "chamfer_mean_m": 0.36, "inference_ms": 10.0}
PHANTOM_M = 0.5
"""A predicted point farther than this from every lidar point is a phantom [m] (issue 23)."""
COVERAGE_M = 0.3
"""A lidar point within this of a predicted point is covered [m] (issue 23)."""
MAPPER_TARGETS = {"phantom_fraction": 0.05, "coverage": 0.60}
"""Issue 23's targets for the shipped model: phantoms <= 5 %, coverage >= 60 %."""


def phantom_coverage(clouds: list[np.ndarray], truths: list[np.ndarray]) -> dict:
    """Pooled over the scans: the fraction of predicted points more than `PHANTOM_M` (and 1 m) from
    the scan's truth, the fraction of truth points within `COVERAGE_M` of the scan's prediction,
    and the mean number of predicted points a scan (None where nothing is counted)."""
    from scipy.spatial import cKDTree

    far, far1, n_pred, covered, n_truth = 0, 0, 0, 0, 0
    for p, q in zip(clouds, truths):
        p, q = np.asarray(p, float).reshape(-1, 2), np.asarray(q, float).reshape(-1, 2)
        n_pred += len(p)
        n_truth += len(q)
        if len(p) and len(q):
            d, _ = cKDTree(q).query(p, k=1)
            far += int(np.sum(d > PHANTOM_M))
            far1 += int(np.sum(d > 1.0))
            d, _ = cKDTree(p).query(q, k=1, distance_upper_bound=COVERAGE_M)
            covered += int(np.sum(np.isfinite(d)))
        elif len(p):  # nothing to see, all of it is phantom
            far += len(p)
            far1 += len(p)
    return {"phantom_fraction": far / n_pred if n_pred else None, "phantom_fraction_1m": far1 / n_pred if n_pred else None,
            "coverage": covered / n_truth if n_truth else None, "points_per_scan": n_pred / max(len(clouds), 1)}


def choose_cfar_pfa(x_val: np.ndarray, truths: list[np.ndarray]) -> float:
    """Design false-alarm rate of `CFAR_PFAS` with the lowest mean Chamfer distance to ``truths`` on validation scans."""
    best = (np.inf, CFAR_PFAS[0])
    for pfa in CFAR_PFAS:
        _, cd = _distances([cfar_points(x, pfa=pfa) for x in x_val], truths)
        score = np.nanmean(cd) if np.any(np.isfinite(cd)) else np.inf
        if score < best[0]:
            best = (score, pfa)
    return float(best[1])


def _distances(clouds: list[np.ndarray], truths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    mhd = np.array([modified_hausdorff_m(p, q) for p, q in zip(clouds, truths)])
    cd = np.array([chamfer_distance_m(p, q) for p, q in zip(clouds, truths)])
    return mhd, cd


def _stats(prefix: str, mhd: np.ndarray, cd: np.ndarray, suffix: str = "") -> dict:
    ok = np.isfinite(mhd) & np.isfinite(cd)
    out = {f"{prefix}empty_scans{suffix}": int(np.sum(~ok))}
    for name, v in (("mhd", mhd[ok]), ("chamfer", cd[ok])):
        for stat, fn in (("mean", np.mean), ("median", np.median), ("p90", lambda a: np.percentile(a, 90))):
            out[f"{prefix}{name}_{stat}_m{suffix}"] = float(fn(v)) if v.size else None
    return out


def choose_baseline_threshold(x_val: np.ndarray, truths: list[np.ndarray]) -> float:
    """Threshold of ``BASELINE_THRESHOLDS`` with the lowest mean Chamfer distance to ``truths`` on validation scans."""
    best = (np.inf, BASELINE_THRESHOLDS[0])
    for th in BASELINE_THRESHOLDS:
        _, cd = _distances([threshold_points(x, th) for x in x_val], truths)
        score = np.nanmean(cd) if np.any(np.isfinite(cd)) else np.inf
        if score < best[0]:
            best = (score, th)
    return float(best[1])


def bench_pointcloud(
    dataset_dir: Path | str = "runs/pc_dataset",
    checkpoint: Path | str | None = None,
    *,
    baseline_threshold: float | None = None,
    cfar_pfa: float | None = None,
    max_scans: int | None = None,
    timing_repeats: int = 100,
) -> dict:
    """Point-cloud benchmark on the test split; returns one flat dict (see module docstring).

    Keys: ``mhd_{mean,median,p90}_m``, ``chamfer_{mean,median,p90}_m`` against the lidar slice,
    the same with ``baseline_`` (threshold) and ``cfar_`` (CFAR), and all of them again with
    ``_vs_visible_lidar`` and ``_vs_labels``; ``phantom_fraction``, ``phantom_fraction_1m``,
    ``coverage``, ``points_per_scan`` for each of the three (module docstring), ``cfar_pfa``,
    ``mapper_targets`` and ``meets_mapper_targets`` (phantoms <= 5 %, coverage >= 60 %, both
    better than the CFAR's); ``empty_scans*``, ``truth``, ``truth_points_mean``, ``label_points_mean``,
    ``scans``, ``test_scenes``, ``train_scans``, ``inference_ms`` (median of one scan's
    ``PointCloudModel.points`` on one thread, p90 too), ``baseline_threshold``, ``mask_preset``,
    ``targets`` and ``meets_targets`` (against the lidar slice: MHD and CD means within the
    targets and both below the baseline's, inference within 10 ms).
    """
    x_te, m_te, lid_te, rows = load_split(dataset_dir, "test")
    if len(rows) == 0:
        raise DatasetError(f"dataset {dataset_dir} has no test scans")
    if max_scans is not None:
        x_te, m_te, lid_te, rows = x_te[:max_scans], m_te[:max_scans], lid_te[:max_scans], rows[:max_scans]
    model = PointCloudModel(checkpoint)
    rule = MaskPreset[load_manifest(dataset_dir)["preset"].upper()].value
    x_va, _, lid_va, _ = load_split(dataset_dir, "val")
    lid_va = [np.asarray(q, float) for q in lid_va]
    if baseline_threshold is None:
        baseline_threshold = choose_baseline_threshold(x_va, lid_va) if len(x_va) else 0.5
    if cfar_pfa is None:
        cfar_pfa = choose_cfar_pfa(x_va, lid_va) if len(x_va) else CFAR_PFAS[0]
    with one_core():
        pred = [model.points(x) for x in x_te]
        t = time_ms(lambda: model.points(x_te[0]), timing_repeats, warmup=5)
    base = [threshold_points(x, baseline_threshold) for x in x_te]
    cfar = [cfar_points(x, pfa=cfar_pfa) for x in x_te]
    truths = {
        "": [np.asarray(q, float) for q in lid_te],
        "_vs_visible_lidar": [visible_lidar(x, q, rule) for x, q in zip(x_te, lid_te)],
        "_vs_labels": [mask_to_points(m) for m in m_te],
    }
    out: dict = {}
    for suffix, ref in truths.items():
        for prefix, clouds in (("", pred), ("baseline_", base), ("cfar_", cfar)):
            out.update(_stats(prefix, *_distances(clouds, ref), suffix))
    for prefix, clouds in (("", pred), ("baseline_", base), ("cfar_", cfar)):
        out.update({f"{prefix}{k}": v for k, v in phantom_coverage(clouds, truths[""]).items()})
    out.update({
        "truth": "lidar slice -0.25 < z < 0.5 m, |azimuth| <= 75 deg, range <= 12.29 m",
        "truth_points_mean": float(np.mean([len(q) for q in truths[""]])),
        "label_points_mean": float(np.mean([len(q) for q in truths["_vs_labels"]])),
        "scans": int(len(rows)),
        "test_scenes": int(len({r["scene_index"] for r in rows})),
        "train_scans": int(model.meta.get("train_scans", -1)),
        "inference_ms": t["median"],
        "inference_ms_p90": t["p90"],
        "baseline_threshold": float(baseline_threshold),
        "cfar_pfa": float(cfar_pfa),
        "mapper_targets": MAPPER_TARGETS,
        "mask_preset": model.meta.get("mask_preset"),
        "checkpoint": str(checkpoint) if checkpoint else "default (uavsar/models/unet.pt)",
        "targets": TARGETS,
    })
    out["meets_targets"] = bool(
        out["mhd_mean_m"] is not None and out["mhd_mean_m"] <= TARGETS["mhd_mean_m"]
        and out["chamfer_mean_m"] <= TARGETS["chamfer_mean_m"] and out["inference_ms"] <= TARGETS["inference_ms"]
        and out["baseline_mhd_mean_m"] is not None and out["mhd_mean_m"] < out["baseline_mhd_mean_m"]
        and out["chamfer_mean_m"] < out["baseline_chamfer_mean_m"]
    )
    out["meets_mapper_targets"] = bool(
        out["phantom_fraction"] is not None and out["phantom_fraction"] <= MAPPER_TARGETS["phantom_fraction"]
        and out["coverage"] is not None and out["coverage"] >= MAPPER_TARGETS["coverage"]
        and (out["cfar_phantom_fraction"] is None or out["phantom_fraction"] < out["cfar_phantom_fraction"])
        and (out["cfar_coverage"] is None or out["coverage"] > out["cfar_coverage"])
    )
    return out
