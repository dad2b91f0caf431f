"""Evaluation of selection strategies at equal keyframe budgets (docs/EVALUATION.md).

Metrics per sequence and strategy:

* ``kfcr`` = 100 (1 - keyframes / frames).
* Dropped-frame prediction: every non-keyframe is predicted by warping its nearest preceding and
  following keyframes into it (depth and poses of the log): each pixel from whichever of the two
  predicts it better where both see it (the per-pixel minimum of the two errors: which one is
  nearer in time does not matter to someone who trains on the kept frames), else from the one
  that sees it; ``dropped_l1`` (mean |I - I^| on gray [0, 1]) and ``dropped_psnr`` (dB, peak 1)
  over the covered pixels, ``uncovered`` the fraction no keyframe explains. Means over dropped
  frames; ``*_worst5`` the worst 5 % (95th percentile of L1 and uncovered, 5th of PSNR).
* The same prediction with the uncovered pixels filled from the temporally nearest keyframe as it
  is (what a viewer of the kept frames sees there): ``pooled_psnr`` (one MSE over every pixel of
  every dropped frame, then the log: near-static frames cannot dominate it) and
  ``dropped_l1_full`` (mean L1 over every pixel of every dropped frame), the headline metrics;
  ``pooled_psnr_nearer`` and ``dropped_l1_full_nearer`` the same with each pixel from the
  keyframe nearer in time that sees it (the earlier on a tie), the judge before issue 35.
* Reconstruction (:mod:`.tsdf`, with Open3D): the kept frames' depth TSDF-fused at 2 cm against
  the scene's true surface (the renderer's noise-free depth of every frame) or, for logs without
  truth, the all-frames fusion: ``tsdf_accuracy``, ``tsdf_completeness``, ``tsdf_chamfer`` (m) and
  ``tsdf_fscore`` at 2 cm; ``tsdf_fscore_all`` against the all-frames fusion.
* 3D: every 2nd pixel of every frame back-projected into the world, voxel-downsampled
  (``voxel`` m, 1 cm): ``accuracy`` (mean distance keyframe cloud -> all-frames cloud),
  ``completeness`` (all -> keyframes), ``chamfer`` (their mean), ``normal_consistency`` (mean
  |n . n'| to the nearest neighbour, both directions, normals from the depth maps),
  ``coverage`` (fraction of the all-frames voxels the keyframes observe). scipy's cKDTree.
* ``dynamic_coverage`` (synthetic scenes): the fraction of frames showing a dynamic object for
  which a keyframe within +-0.2 s also shows one; ``keyframe_phases`` the keyframes each phase of
  the scene holds (parked, slow, fast, a person crossing, ...).
* ``worst_frame_cost``, ``mean_frame_cost``: the dropped frames' predicted cost under the default
  strategy's objective (the paper's error per pixel at its analysis scale, each pixel from the
  better of the two keyframes), from its table; on its rows ``uniform_keyframes_at_worst``, how
  many keyframes uniform needs for a worst frame no costlier (``--max-frame-error``'s question).
* ``ms_per_frame``: selector time per frame.

May import synthetic, selection, converters and the frame model; matplotlib and open3d lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..frames import Frame
from ..progress import NO_PROGRESS, Progress
from ..selection.base import SelectorConfig
from ..selection.budget import Calibrated, Tables, calibrate
from ..selection.metrics import to_gray
from ..selection.offline.analysis import Small, small
from ..selection.offline.programme import figures
from ..selection.offline.scoring import PairScorer
from ..selection.offline.table import CostTable, changed_region
from ..selection.registry import DEFAULT_STRATEGY, STRATEGIES, StrategySpec
from ..selection.warp import Warper
from . import tsdf as tsdf_module

COLUMNS = (
    "sequence",
    "budget",
    "target",
    "reachable",
    "strategy",
    "frames",
    "keyframes",
    "kfcr",
    "dropped_l1",
    "dropped_psnr",
    "pooled_psnr",
    "dropped_l1_full",
    "pooled_psnr_nearer",
    "dropped_l1_full_nearer",
    "uncovered",
    "tsdf_accuracy",
    "tsdf_completeness",
    "tsdf_chamfer",
    "tsdf_fscore",
    "tsdf_fscore_all",
    "accuracy",
    "completeness",
    "chamfer",
    "normal_consistency",
    "coverage",
    "dynamic_coverage",
    "dynamic_gap",
    "dynamic_psnr",
    "keyframe_phases",
    "worst_frame_cost",
    "mean_frame_cost",
    "uniform_keyframes_at_worst",
    "ms_per_frame",
)


# --- metrics ------------------------------------------------------------------------------------


def _neighbours(kf: Sequence[int], i: int) -> list[int]:
    """The nearest keyframe positions before and after ``i``, the nearer in time first (the
    earlier on a tie)."""
    at = bisect.bisect_left(kf, i)
    sources = ([kf[at - 1]] if at > 0 else []) + ([kf[at]] if at < len(kf) else [])
    return sorted(sources, key=lambda k: (abs(k - i), k))


class ChangedRegions:
    """The changed region of a dropped frame between two keyframes, found as the default
    strategy's objective finds it (:func:`~..selection.offline.table.changed_region`: its pair
    scorer's cost maps at its analysis width, the pixels both keyframes see and on whose cost
    they disagree by more than ``change``), at the frame's full size (each analysis pixel a
    block). The judge and the objective are one rule: both take that region from one keyframe
    as a whole."""

    def __init__(self, frames: Sequence[Frame], width: int, change: float) -> None:
        self.frames, self.width, self.change = frames, width, change
        config = SelectorConfig()
        self._scorer = PairScorer(config.alpha, config.beta, 0.0)
        self._small: dict[int, Small] = {}

    def _at(self, i: int) -> Small:
        if i not in self._small:
            self._small[i] = small(self.frames[i], self.width)
        return self._small[i]

    def region(self, before: int, i: int, after: int) -> np.ndarray:
        if not math.isfinite(self.change):
            return np.zeros((self.frames[i].camera.height, self.frames[i].camera.width), bool)
        cur = self._at(i)
        maps = []
        for k in (before, after):
            out = np.empty_like(cur.gray)
            self._scorer.score(self._at(k), cur, out)
            maps.append(out)
        coarse = changed_region(maps[0], maps[1], self.change).astype(np.uint8)
        c = self.frames[i].camera
        return cv2.resize(coarse, (c.width, c.height), interpolation=cv2.INTER_NEAREST) > 0


def default_changed_regions(frames: Sequence[Frame]) -> ChangedRegions:
    """The judge's changed regions at the default strategy's analysis width and ``change``."""
    params = STRATEGIES[DEFAULT_STRATEGY].params
    return ChangedRegions(frames, int(params["width"] or 64), float(params["change"] or math.inf))


def _whole(
    errors: dict[int, np.ndarray], fills: dict[int, np.ndarray], where: np.ndarray
) -> np.ndarray | None:
    """The per-pixel errors over ``where`` of the keyframe that explains that region best as a
    whole (least summed square error; where its warp does not reach, itself as it is); None
    for an empty region."""
    if not where.any():
        return None
    best, least = None, math.inf
    for k, err in errors.items():
        pred = np.where(np.isfinite(err[where]), err[where], fills[k][where]).astype(np.float64)
        sse = float(np.sum(pred**2))
        if sse < least:
            best, least = pred, sse
    return best


def prediction_errors(
    frames: Sequence[Frame],
    keyframes: Sequence[int],
    grays: Sequence[np.ndarray] | None = None,
    moving: Sequence[np.ndarray] | None = None,
    regions: ChangedRegions | None = None,
) -> dict:
    """Dropped-frame prediction from the nearest keyframes on each side (see module doc): each
    pixel from the better of the two where both see it, but the changed region (``regions``, by
    default the default strategy's: :class:`ChangedRegions`) from one of them as a whole; and
    (``*_nearer``) each pixel from the nearer in time. With ``moving`` (per frame, the pixels of
    objects that move), ``dynamic_psnr``: each dropped frame's moving pixels from one keyframe
    as a whole, the better of its two neighbours over them, pooled."""
    grays = grays or [to_gray(f.rgb) for f in frames]
    regions = regions or default_changed_regions(frames)
    positions = {f.index: i for i, f in enumerate(frames)}
    kf = sorted(positions[k] for k in keyframes)
    kf_set = set(kf)
    warpers = (Warper(), Warper())
    l1s, psnrs, uncovered = [], [], []
    sq = {"best": 0.0, "nearer": 0.0}
    ab = {"best": 0.0, "nearer": 0.0}
    full_pixels = 0
    moving_sq, moving_pixels = 0.0, 0
    for i, frame in enumerate(frames):
        if i in kf_set:
            continue
        sources = _neighbours(kf, i)
        # per source, |warped - I| where it sees the pixel, inf elsewhere
        errors: dict[int, np.ndarray] = {}
        for warper, k in zip(warpers, sources, strict=False):
            key = frames[k]
            warper.warp(
                grays[k],
                np.ascontiguousarray(key.depth),
                key.camera,
                key.pose,
                frame.camera,
                frame.pose,
            )
            errors[k] = np.where(warper.mask, np.abs(warper.warped - grays[i]), np.inf)
        fills = {k: np.abs(grays[k] - grays[i]) for k in sources}  # a keyframe as it is
        first = errors[sources[0]]
        best = np.minimum.reduce(list(errors.values()))
        nearer = (
            first if len(sources) == 1 else np.where(np.isfinite(first), first, errors[sources[1]])
        )
        covered = np.isfinite(best)
        uncovered.append(1.0 - covered.mean())
        fill = fills[sources[0]]  # what a viewer of the kept frames sees there: the nearest
        judged = np.where(covered, best, fill).astype(np.float64)
        if len(sources) == 2:
            changed = regions.region(min(sources), i, max(sources))
            whole = _whole(errors, fills, changed)
            if whole is not None:
                judged[changed] = whole
        for rule, full in (("best", judged), ("nearer", np.where(covered, nearer, fill))):
            full = full.astype(np.float64)
            sq[rule] += float(np.sum(full**2))
            ab[rule] += float(np.sum(full))
        full_pixels += best.size
        if covered.any():
            diff = judged[covered]
            l1s.append(float(diff.mean()))
            psnrs.append(10 * math.log10(1.0 / max(float(np.mean(diff**2)), 1e-12)))
        if moving is not None:
            whole = _whole(errors, fills, moving[i])
            if whole is not None:
                moving_sq += float(np.sum(whole**2))
                moving_pixels += whole.size
    dynamic = math.nan
    if moving is not None and moving_pixels:
        dynamic = 10 * math.log10(1.0 / max(moving_sq / moving_pixels, 1e-12))
    elif moving is not None and any(m.any() for m in moving):
        dynamic = math.inf  # every frame showing one kept
    if not uncovered:  # every frame kept
        return {
            "dropped_l1": 0.0,
            "dropped_psnr": math.inf,
            "pooled_psnr": math.inf,
            "dropped_l1_full": 0.0,
            "pooled_psnr_nearer": math.inf,
            "dropped_l1_full_nearer": 0.0,
            "uncovered": 0.0,
            "dropped_l1_worst5": 0.0,
            "dropped_psnr_worst5": math.inf,
            "uncovered_worst5": 0.0,
            "dynamic_psnr": dynamic,
        }
    nan = math.nan

    def pooled(total: float) -> float:
        return 10 * math.log10(1.0 / max(total / full_pixels, 1e-12))

    return {
        "dropped_l1": float(np.mean(l1s)) if l1s else nan,
        "dropped_psnr": float(np.mean(psnrs)) if psnrs else nan,
        "pooled_psnr": pooled(sq["best"]),
        "dropped_l1_full": ab["best"] / full_pixels,
        "pooled_psnr_nearer": pooled(sq["nearer"]),
        "dropped_l1_full_nearer": ab["nearer"] / full_pixels,
        "uncovered": float(np.mean(uncovered)),
        "dropped_l1_worst5": float(np.percentile(l1s, 95)) if l1s else nan,
        "dropped_psnr_worst5": float(np.percentile(psnrs, 5)) if psnrs else nan,
        "uncovered_worst5": float(np.percentile(uncovered, 95)),
        "dynamic_psnr": dynamic,
    }


@dataclass
class Cloud:
    """A voxel-downsampled world point cloud with normals and its voxel keys."""

    points: np.ndarray
    normals: np.ndarray
    keys: np.ndarray
    tree: cKDTree | None = field(default=None, repr=False)

    def kdtree(self) -> cKDTree:
        if self.tree is None:
            self.tree = cKDTree(self.points)
        return self.tree


def camera_points(depth: np.ndarray, frame: Frame, stride: int) -> np.ndarray:
    """Every ``stride``-th pixel of ``depth`` (a depth map of ``frame``'s camera) back-projected
    into the camera: an H' x W' x 3 array."""
    c = frame.camera
    z = depth[::stride, ::stride].astype(np.float64)
    v, u = np.mgrid[0 : c.height : stride, 0 : c.width : stride]
    return np.stack([(u - c.cx) * z / c.fx, (v - c.cy) * z / c.fy, z], -1)


def frame_points(frame: Frame, stride: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """World points and unit normals (from the depth map) of every ``stride``-th valid pixel."""
    cam = camera_points(np.nan_to_num(frame.depth), frame, stride)
    z = cam[..., 2]
    du = np.zeros_like(cam)
    dv = np.zeros_like(cam)
    du[:, :-1] = cam[:, 1:] - cam[:, :-1]
    dv[:-1] = cam[1:] - cam[:-1]
    normals = np.cross(du, dv)
    norm = np.linalg.norm(normals, axis=-1)
    valid = (z > 0) & (norm > 0)
    valid[:, -1] = valid[-1, :] = False
    valid[:, :-1] &= z[:, 1:] > 0
    valid[:-1] &= z[1:] > 0
    pts = cam[valid] @ frame.pose[:3, :3].T + frame.pose[:3, 3]
    nrm = (normals[valid] / norm[valid][:, None]) @ frame.pose[:3, :3].T
    return pts, nrm


def build_cloud(parts: list[tuple[np.ndarray, np.ndarray]], voxel: float) -> Cloud:
    if not parts:
        return Cloud(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))
    pts = np.concatenate([p for p, _ in parts])
    nrm = np.concatenate([n for _, n in parts])
    cells = np.floor(pts / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    return _dedup(pts, nrm, keys)


def _dedup(pts, nrm, keys) -> Cloud:
    keys_u, first = np.unique(keys, return_index=True)
    return Cloud(pts[first], nrm[first], keys_u)


def cloud_metrics(
    all_cloud: Cloud, parts_all: list, keyframe_positions: Sequence[int], voxel: float
) -> dict:
    """3D metrics of the keyframes' cloud against ``all_cloud`` (same voxel grid)."""
    # keyframe voxels share the all-frames grid: their keys are a subset of the all-frames keys
    pts = np.concatenate([parts_all[k][0] for k in keyframe_positions])
    nrm = np.concatenate([parts_all[k][1] for k in keyframe_positions])
    origin = np.floor(np.concatenate([p for p, _ in parts_all]).min(axis=0) / voxel).astype(
        np.int64
    )
    cells = np.floor(pts / voxel).astype(np.int64) - origin
    all_cells = np.floor(all_cloud.points / voxel).astype(np.int64) - origin
    span = np.maximum(cells.max(axis=0), all_cells.max(axis=0)) + 1
    key = lambda c: (c[:, 0] * span[1] + c[:, 1]) * span[2] + c[:, 2]  # noqa: E731
    kf_cloud = _dedup(pts, nrm, key(cells))
    all_keys = key(all_cells)
    d_acc, i_acc = all_cloud.kdtree().query(kf_cloud.points)
    d_comp, i_comp = kf_cloud.kdtree().query(all_cloud.points)
    nc_a = np.abs(np.sum(kf_cloud.normals * all_cloud.normals[i_acc], axis=1)).mean()
    nc_b = np.abs(np.sum(all_cloud.normals * kf_cloud.normals[i_comp], axis=1)).mean()
    accuracy, completeness = float(d_acc.mean()), float(d_comp.mean())
    return {
        "accuracy": accuracy,
        "completeness": completeness,
        "chamfer": (accuracy + completeness) / 2,
        "normal_consistency": float((nc_a + nc_b) / 2),
        "coverage": float(np.isin(all_keys, kf_cloud.keys).mean()),
    }


def _nearest(
    frames: Sequence[Frame], keyframes: Sequence[int], dynamic: Sequence[bool] | None
) -> np.ndarray | None:
    """For each frame showing a moving object, the time (s) to the nearest keyframe that shows
    one (inf where none does); None without such frames or without ``dynamic``."""
    if dynamic is None or not any(dynamic):
        return None
    stamps = np.array([f.timestamp_ns for f in frames]) / 1e9
    positions = {f.index: i for i, f in enumerate(frames)}
    kept = np.array([stamps[positions[k]] for k in keyframes if dynamic[positions[k]]])
    shown = stamps[np.asarray(dynamic, bool)]
    if not kept.size:
        return np.full(shown.size, np.inf)
    return np.min(np.abs(kept[None, :] - shown[:, None]), axis=1)


def dynamic_coverage(
    frames: Sequence[Frame],
    keyframes: Sequence[int],
    dynamic: Sequence[bool] | None,
    window_s: float = 0.2,
) -> float:
    """The fraction of the frames showing a moving object with a keyframe within ``window_s``
    that shows one (NaN without such frames)."""
    near = _nearest(frames, keyframes, dynamic)
    return math.nan if near is None else float(np.mean(near <= window_s))


def dynamic_gap(
    frames: Sequence[Frame], keyframes: Sequence[int], dynamic: Sequence[bool] | None
) -> float:
    """The mean over the frames showing a moving object of the time (s) to the nearest keyframe
    that shows one; where no keyframe does, the log's span, the most it can be (NaN without
    such frames)."""
    near = _nearest(frames, keyframes, dynamic)
    if near is None:
        return math.nan
    span = (frames[-1].timestamp_ns - frames[0].timestamp_ns) / 1e9
    return float(np.mean(np.minimum(near, span)))


def keyframe_phases(phases: Sequence[str] | None, positions: Sequence[int]) -> str:
    """How many keyframes each phase holds, against its frames, in the order the phases first
    come: ``"static 1/30, slow 7/57"`` ("" without phases)."""
    if phases is None:
        return ""
    frames = Counter(phases)
    kept = Counter(phases[k] for k in positions)
    return ", ".join(f"{phase} {kept[phase]}/{count}" for phase, count in frames.items())


class Sequence3D:
    """Per-sequence data shared by every strategy's evaluation (computed once)."""

    def __init__(
        self,
        name: str,
        frames: Sequence[Frame],
        moving: Sequence[np.ndarray] | None = None,
        voxel: float = 0.01,
        truth: np.ndarray | None = None,
        tsdf: bool = True,
        phases: Sequence[str] | None = None,
    ) -> None:
        self.name = name
        self.frames = list(frames)
        self.moving = moving  # per frame, the pixels of objects that move (synthetic scenes)
        self.dynamic = None if moving is None else [bool(m.any()) for m in moving]
        self.phases = phases  # per frame, its phase (synthetic scenes): where keyframes land
        self.voxel = voxel
        self.grays = [to_gray(f.rgb) for f in self.frames]
        self.regions = default_changed_regions(self.frames)  # its analysis frames kept
        self.parts = [frame_points(f) for f in self.frames]
        self.cloud = build_cloud(self.parts, voxel)
        self.tsdf = tsdf and tsdf_module.open3d() is not None
        self.fused_all: tsdf_module.Reference | None = None
        self.truth: tsdf_module.Reference | None = None
        if self.tsdf:
            fused = tsdf_module.fuse(self.frames)
            assert fused is not None
            self.fused_all = tsdf_module.Reference(fused)
            self.truth = self.fused_all if truth is None else tsdf_module.Reference(truth)

    def evaluate(self, calibrated: Calibrated) -> dict:
        result = calibrated.result
        keyframes = result.keyframe_indices
        positions = {f.index: i for i, f in enumerate(self.frames)}
        row = {
            "sequence": self.name,
            "strategy": calibrated.strategy,
            "frames": result.frames,
            "keyframes": result.keyframes,
            "kfcr": result.kfcr,
        }
        row.update(prediction_errors(self.frames, keyframes, self.grays, self.moving, self.regions))
        row.update(
            cloud_metrics(self.cloud, self.parts, [positions[k] for k in keyframes], self.voxel)
        )
        kept = [self.frames[positions[k]] for k in keyframes]
        points = tsdf_module.fuse(kept) if self.tsdf else None
        surface = tsdf_module.surface_metrics(points, self.truth)
        row.update({f"tsdf_{k}": surface[k] for k in ("accuracy", "completeness", "chamfer")})
        row["tsdf_fscore"] = surface["fscore"]
        if self.truth is not self.fused_all:  # without truth, the fusion was the reference
            surface = tsdf_module.surface_metrics(points, self.fused_all)
        row["tsdf_fscore_all"] = surface["fscore"]
        row["dynamic_coverage"] = dynamic_coverage(self.frames, keyframes, self.dynamic)
        row["dynamic_gap"] = dynamic_gap(self.frames, keyframes, self.dynamic)
        row["keyframe_phases"] = keyframe_phases(self.phases, [positions[k] for k in keyframes])
        row["ms_per_frame"] = 1000 * calibrated.seconds / max(result.frames, 1)
        row["params"] = calibrated.params
        return row


# --- running an evaluation -----------------------------------------------------------------------

SUITE_SIZE = (256, 192)
SUITE_FRAMES = 150


def truth_points(rendered: Sequence, stride: int = 2) -> np.ndarray:
    """The true surface a synthetic sequence shows: every ``stride``-th pixel of the renderer's
    noise-free depth of every frame, in the world, one point per TSDF voxel."""
    parts = []
    for r in rendered:
        cam = camera_points(r.clean_depth, r.frame, stride)
        z = cam[..., 2]
        ok = np.isfinite(z) & (z > 0) & (z < tsdf_module.DEPTH_MAX)
        parts.append(cam[ok] @ r.frame.pose[:3, :3].T + r.frame.pose[:3, 3])
    return tsdf_module.downsample(np.concatenate(parts), tsdf_module.VOXEL / 2)


def suite_sequences(
    frames: int = SUITE_FRAMES,
    size: tuple[int, int] = SUITE_SIZE,
    voxel: float = 0.01,
    scenes: Sequence[str] | None = None,
):
    """The named synthetic scenes, rendered (seed 0) and prepared for evaluation."""
    from ..errors import InputError
    from ..synthetic import SCENES, SUITE, render_frames

    for name in scenes or SUITE:
        try:
            rendered = list(render_frames(name, frames=min(frames, SCENES[name][1]), size=size))
        except InputError:  # e.g. tum-fr1-xyz without its trajectory files
            continue
        yield Sequence3D(
            name,
            [r.frame for r in rendered],
            [r.moving_mask for r in rendered],
            voxel,
            truth_points(rendered),
            phases=[r.phase for r in rendered],
        )


def frame_cost_columns(
    seq: Sequence3D, kept: list[tuple[dict, list[int]]], tables: Tables, config: SelectorConfig
) -> None:
    """Each row's ``worst_frame_cost`` and ``mean_frame_cost``: its dropped frames' predicted
    cost under the default strategy's objective (from that strategy's table of this sequence;
    NaN without one, or where a gap passes its band); on the default strategy's rows
    ``uniform_keyframes_at_worst``: the fewest keyframes with which uniform's worst frame costs
    no more than the row's (searched over every count the band can score)."""
    table = next((t for k, t in tables.items() if k[0] == DEFAULT_STRATEGY and t is not None), None)
    positions = {f.index: i for i, f in enumerate(seq.frames)}
    for row, keyframes in kept:
        worst, mean = math.nan, math.nan
        if isinstance(table, CostTable):
            worst, mean = figures(sorted(positions[k] for k in keyframes), table)
        row["worst_frame_cost"], row["mean_frame_cost"] = worst, mean
        if row["strategy"] == DEFAULT_STRATEGY and isinstance(table, CostTable):
            row["uniform_keyframes_at_worst"] = _uniform_count_at(seq, table, worst, config)


def _uniform_count_at(
    seq: Sequence3D, table: CostTable, worst: float, config: SelectorConfig
) -> int | None:
    """The fewest keyframes (1 to all) with which uniform's worst frame costs at most ``worst``
    on ``table``; None if ``worst`` is NaN."""
    if math.isnan(worst):
        return None
    positions = {f.index: i for i, f in enumerate(seq.frames)}
    for count in range(1, len(seq.frames) + 1):
        kept = calibrate("uniform", seq.frames, count, config).result.keyframe_indices
        theirs, _ = figures(sorted(positions[k] for k in kept), table)
        if theirs <= worst:  # NaN (a gap past the band) never meets it
            return len(kept)
    return len(seq.frames)


def budget_label(budget: StrategySpec) -> str:
    if budget.target_kfcr is not None:
        return f"KFCR {budget.target_kfcr:g}"
    if budget.keyframes is not None:
        return f"{budget.keyframes} keyframes"
    return "defaults"


def evaluate_all(
    sequences: Iterable[Sequence3D],
    strategies: Sequence[str],
    budgets: StrategySpec | Sequence[StrategySpec] | None = None,
    progress: Progress = NO_PROGRESS,
) -> tuple[list[dict], dict]:
    """Rows of metrics (one per sequence, budget and strategy) and the per-sequence adaptive
    traces (at the first budget). Each budget gives the keyframe count and the paper's parameters
    for every strategy; a row is ``reachable`` when its count is within 1 of the target."""
    if budgets is None:
        budgets = [StrategySpec()]
    elif isinstance(budgets, StrategySpec):
        budgets = [budgets]
    rows, traces = [], {}
    progress.begin("eval")
    for seq in sequences:
        tables: Tables = {}  # an offline strategy's analysis, shared by the budgets
        n = len(seq.frames)
        # the smallest count first: its analysis band is the widest, and serves the others
        ordered = sorted(budgets, key=lambda b: b.target(n) or n)
        seq_rows = []
        for budget in ordered:
            target = budget.target(n)
            kept = []
            for name in strategies:
                calibrated = calibrate(name, seq.frames, target, budget.config, tables=tables)
                row = seq.evaluate(calibrated)
                row["budget"] = budget_label(budget)
                row["target"] = target
                row["reachable"] = target is None or abs(row["keyframes"] - target) <= 1
                seq_rows.append(row)
                kept.append((row, calibrated.result.keyframe_indices))
                if name == "adaptive" and budget is budgets[0]:
                    traces[seq.name] = [
                        (d.frame_index, d.error, d.threshold, d.is_keyframe)
                        for d in calibrated.result.decisions
                    ]
                progress.step(label=f"eval {seq.name} {row['budget']}: {name}")
            frame_cost_columns(seq, kept, tables, budget.config)
        labels = [budget_label(b) for b in budgets]
        rows += sorted(seq_rows, key=lambda r: labels.index(r["budget"]))  # stable: strategies
    return rows, traces
