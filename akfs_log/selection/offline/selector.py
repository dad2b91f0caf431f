"""The ``optimal`` strategy behind the :class:`~..base.Selector` interface: :meth:`analyse`
streams pass 1 (:mod:`.table`) and solves the programme (:mod:`.programme`); ``update`` then
replays the plan frame by frame, scoring each frame against the last keyframe
(:mod:`.scoring`) so that the outputs carry the same channels as the paper's rule.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from ...errors import ConfigError, ProcessingError
from ...frames import Frame
from ..base import (
    DebugImages,
    Decision,
    FrameCost,
    KeyframeSaving,
    OfflineSelector,
    Plan,
    Reason,
    SelectorConfig,
)
from .analysis import Small, small
from .programme import bounded, plan
from .scoring import PairResult, PairScorer
from .table import CostTable, OnFrame, alone_cost, explained

Array = np.ndarray
# with a budget: the longest gap, in mean gaps; segments longer than FREE_SPREAD mean gaps start
# and end only on a grid of one frame in GRID_SPREAD mean gaps, so that the far pairs are scored
# from those frames alone (table.py). EVALUATION.md, "The band", has the measurements
SPREAD = 5.0
FREE_SPREAD = 1.25
GRID_SPREAD = 0.25  # one frame in this many mean gaps


class OptimalSelector(OfflineSelector[CostTable]):
    """The offline strategy behind the :class:`Selector` interface: :meth:`analyse` (pass 1 and
    the programme), then the usual ``update`` per frame replays the plan."""

    name = "optimal"

    def __init__(
        self,
        config: SelectorConfig | None,
        keep_debug: bool,
        price: float,
        max_gap_frames: int,
        width: int,
        uncovered: float,
        blur: float,
        max_frame_error: float = 0.0,
        change: float = math.inf,
        hold: float = 0.0,
        max_gap_s: float = math.inf,
    ) -> None:
        """The parameters and their defaults are in the registry (``make_selector("optimal")``):
        ``price`` per keyframe without a budget, the longest gap ``max_gap_frames`` (without a
        budget), the analysis ``width``, the cost of an ``uncovered`` pixel, and
        ``max_frame_error``: instead of a budget, the most a dropped frame may cost (0: none);
        ``change``: how much two keyframes' costs of a pixel may differ before the pixel is
        part of the changed region, explained by one of them as a whole (:func:`.explained`);
        ``hold``: what each changed pixel costs per frame to the nearer keyframe; ``max_gap_s``:
        the longest gap in seconds, budget or not (for fusing depth: no long still stretch
        stands on one depth map)."""
        if not (math.isfinite(price) and price > 0):
            raise ConfigError(f"`price` must be a number > 0, got {price!r}")
        if not (isinstance(max_gap_frames, int) and max_gap_frames >= 1):
            raise ConfigError(f"`max_gap_frames` must be an integer >= 1, got {max_gap_frames!r}")
        if not (isinstance(width, int) and width >= 8):
            raise ConfigError(f"`width` must be an integer >= 8, got {width!r}")
        for name, value in (
            ("uncovered", uncovered),
            ("blur", blur),
            ("max_frame_error", max_frame_error),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"`{name}` must be a number >= 0, got {value!r}")
        if not (change > 0):  # inf allowed: no changed region, each pixel from the better
            raise ConfigError(f"`change` must be a number > 0, got {change!r}")
        if not (math.isfinite(hold) and hold >= 0):
            raise ConfigError(f"`hold` must be a number >= 0, got {hold!r}")
        if not (max_gap_s > 0):  # inf allowed: the band alone bounds a gap
            raise ConfigError(f"`max_gap_s` must be a number > 0, got {max_gap_s!r}")
        self.blur, self.max_frame_error, self.change = blur, max_frame_error, change
        self.hold, self.max_gap_s = hold, max_gap_s
        self.config = config or SelectorConfig()
        self.keep_debug = keep_debug
        self.price, self.max_gap, self.width, self.uncovered = (
            price,
            max_gap_frames,
            width,
            uncovered,
        )
        self.table: CostTable | None = None
        self.plan: Plan | None = None
        self.reset()

    def gap_for(self, frames: int | None, target: int | None) -> int:
        """The band, the longest gap a plan may leave: ``max_gap_frames`` without a budget; with
        one, ``SPREAD`` times the mean gap of ``target`` keyframes over ``frames``."""
        return self._spread(frames, target, SPREAD)

    def free_for(self, frames: int | None, target: int | None) -> int:
        """The longest segment that may start and end at any frame: the whole band without a
        budget; with one, ``FREE_SPREAD`` times the mean gap (longer ones join frames of the
        grid, :meth:`grid_for`)."""
        return self._spread(frames, target, FREE_SPREAD)

    def grid_for(self, frames: int | None, target: int | None) -> int:
        """The grid that segments longer than :meth:`free_for` join: every frame without a
        budget; with one, one frame in ``GRID_SPREAD`` mean gaps."""
        if frames is None or target is None:
            return 1
        return max(1, math.ceil(GRID_SPREAD * frames / max(target, 1)))

    def _spread(self, frames: int | None, target: int | None, spread: float) -> int:
        if frames is None or target is None:
            return self.max_gap
        return max(2, math.ceil(spread * frames / max(target, 1)))

    def costs(
        self,
        frames: Iterable[Frame],
        gap: int,
        on_frame: OnFrame = None,
        free: int | None = None,
        grid: int = 1,
    ) -> CostTable:
        c = self.config
        return CostTable(
            frames,
            gap,
            self.width,
            c.alpha,
            c.beta,
            self.uncovered,
            on_frame,
            self.blur > 0,
            free,
            grid,
            self.change,
            self.hold,
        )

    def serves(self, table: CostTable | None, frames: int | None, target: int | None) -> bool:
        """Whether ``table`` (an earlier pass 1 over the same frames) holds every segment this
        budget's own table would: as long a band, as long free segments, the longer ones on a
        grid that has this budget's frames, and sharpness where blur is priced."""
        return (
            table is not None
            and table.gap >= self.gap_for(frames, target)
            and table.free >= min(self.free_for(frames, target), table.gap)
            and (table.free >= table.gap or self.grid_for(frames, target) % table.grid == 0)
            and not (self.blur > 0 and table.sharpness is None)
            and table.change == self.change
            and table.hold == self.hold
        )

    def analyse(
        self,
        frames: Iterable[Frame],
        target: int | None = None,
        length: int | None = None,
        table: CostTable | None = None,
        on_frame: OnFrame = None,
    ) -> Plan:
        """Pass 1 over ``frames`` (``length``: their number, or an upper bound, if known) and the
        programme; ``table`` reuses an earlier pass 1 over the same frames."""
        gap = self.gap_for(length, target)
        if table is None or not self.serves(table, length, target):
            free, grid = self.free_for(length, target), self.grid_for(length, target)
            table = self.costs(frames, gap, on_frame, free, grid)
        self.table = table
        if math.isfinite(self.max_gap_s):
            gap = min(gap, table.frames_within(self.max_gap_s))
        if self.max_frame_error > 0:
            if target is not None:
                raise ConfigError(
                    "`max_frame_error` and a keyframe budget are alternatives: give one"
                )
            self.plan = bounded(table, self.max_frame_error, gap=gap, blur=self.blur)
        else:
            self.plan = plan(table, target, self.price, gap=gap, blur=self.blur)
        self.reset()
        return self.plan

    # pass 2 ---------------------------------------------------------------------------------

    def reset(self) -> None:
        self._position = 0
        self._key: tuple[int, int, Small] | None = None  # position, frame index, analysis frame
        self._mask: Array | None = None
        self._chosen = set(self.plan.indices) if self.plan else set()
        self._scorer = PairScorer(self.config.alpha, self.config.beta, self.uncovered)
        self._back = PairScorer(self.config.alpha, self.config.beta, self.uncovered)
        self._ordinal = 0  # keyframes replayed so far
        # the dropped frames since the last keyframe: position, frame index, analysis frame, and
        # its cost map from that keyframe (their plan costs need the next keyframe too)
        self._stretch: list[tuple[int, int, Small, Array]] = []

    @property
    def mask(self) -> Array | None:
        return self._mask

    def decisions(self, frames: Iterable[Frame]) -> Iterator[tuple[Frame, Decision]]:
        if self.plan is None:  # both passes over frames held in memory
            frames = frames if isinstance(frames, Sequence) else list(frames)
            self.analyse(frames, None, len(frames))
        return super().decisions(frames)

    def update(self, frame: Frame) -> Decision:
        p = self.plan
        if p is None:
            raise ProcessingError("the optimal strategy needs its analysis pass first")
        if self._position >= p.frames:
            raise ProcessingError(
                f"the input gave more frames the second time ({self._position + 1}) than in the "
                f"analysis pass ({p.frames})"
            )
        selected = frame.index in self._chosen
        position = self._position
        self._position += 1
        cur = small(frame, self.width)
        nan = math.nan
        reference = self._key[1] if self._key else None
        debug = None
        cost_map = np.empty_like(cur.gray)  # float32, as the analysis frames are
        if self._key is not None:
            result = self._scorer.score(self._key[2], cur, cost_map)
            self._mask = self._scorer.mask.copy()
            if self.keep_debug:
                debug = DebugImages(
                    cur.gray, self._scorer.warped.copy(), self._scorer.ssim_map.copy(), self._mask
                )
        else:  # the first frame: it explains itself
            result = PairResult(0.0, 0.0, 0.0, 1.0)
            self._mask = np.ones(cur.gray.shape, np.bool_)
            if self.keep_debug:
                debug = DebugImages(cur.gray, cur.gray, np.ones_like(cur.gray), self._mask)
        costs: tuple[FrameCost, ...] = ()
        saving = None
        if selected:
            costs = (*self._settle(cur), FrameCost(frame.index, 0.0))
            saving = self._saving(frame.index)
            self._key = (position, frame.index, cur)
        elif p.keyframes and position > p.keyframes[-1]:  # after the last keyframe: its alone
            assert self._key is not None
            if math.isinf(self.change):  # no changed region: the pair's own figure
                costs = (FrameCost(frame.index, result.cost),)
            else:
                distance = float(position - self._key[0])
                cost, region = alone_cost(
                    cost_map, self.uncovered, self.change, self.hold, distance
                )
                costs = (FrameCost(frame.index, cost, float(region.mean()), region),)
        else:
            self._stretch.append((position, frame.index, cur, cost_map))
        reason = (
            (Reason.FIRST if reference is None else Reason.PLANNED) if selected else Reason.BELOW
        )
        return Decision(
            frame.index,
            frame.timestamp_ns,
            selected,
            reference,
            result.cost,
            result.photo,
            result.ssim,
            nan,
            nan,
            nan,
            nan,
            0.0,
            result.mask_ratio,
            reason,
            p.describe() if reason is Reason.PLANNED else "",
            debug,
            costs,
            saving,
        )

    def _settle(self, key: Small) -> list[FrameCost]:
        """The plan costs of the dropped frames since the last keyframe, now that ``key`` is the
        next one, by pass 1's rule (:func:`.explained`): each pixel from the better of the two
        where both see it, from the one that sees it where only one does, ``uncovered`` where
        neither does, and the changed region from one of them as a whole."""
        out = []
        if self._key is not None:
            after = np.empty_like(self._stretch[0][3]) if self._stretch else None
            end = self._position - 1  # the new keyframe's position
            for position, index, frame, before in self._stretch:
                assert after is not None
                self._back.score(key, frame, after)
                distance = float(min(position - self._key[0], end - position))
                cost, region = explained(
                    before, after, self.uncovered, self.change, self.hold, distance
                )
                out.append(FrameCost(index, cost, float(region.mean()), region))
        self._stretch = []
        return out

    def _saving(self, index: int) -> KeyframeSaving | None:
        """What keeping the plan's next keyframe (frame ``index``) saved, by the programme."""
        p = self.plan
        assert p is not None
        i = self._ordinal
        self._ordinal += 1
        if i >= len(p.savings) or p.indices[i] != index:
            return None
        with_it, without = p.savings[i]
        return KeyframeSaving(
            p.indices[i - 1] if i > 0 else None,
            p.indices[i + 1] if i + 1 < len(p.indices) else None,
            with_it,
            without,
            p.price,
        )
