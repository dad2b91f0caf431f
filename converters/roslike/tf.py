"""A TF buffer: transforms between named frames over time, as ROS's tf2 defines them.

Each edge ``parent -> child`` holds either one static transform (``/tf_static``, valid at all
times) or a time series (``/tf``), interpolated at lookup time (linear translation, SLERP
rotation) and never extrapolated beyond ``max_extrapolation``. A lookup chains edges through the
tree from the target frame up to the source frame's common ancestor. Transforms are
``T_parent_child``: they map child-frame coordinates into the parent frame.

A depth camera of its own is registered into the colour camera with the TF's transform between
their frames (:func:`registration_for`).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import (
    QUATERNION_TOLERANCE,
    CameraModel,
    quaternion_matrix,
    slerp,
    unit_quaternions,
)

from ..geometry.registration import Registration
from .messages import CalibrationMsg, as_transforms, camera_of

log = logging.getLogger(__name__)

MAX_DEPTH = 1000  # frames in one chain at most, as tf2's BufferCore MAX_GRAPH_DEPTH


def matrix(translation, quaternion_xyzw) -> np.ndarray:
    """4x4 transform from a translation and a unit quaternion (x, y, z, w)."""
    t = np.asarray(translation, dtype=np.float64)
    if not (np.all(np.isfinite(quaternion_xyzw)) and np.all(np.isfinite(t))):
        raise ValueError("NaN or infinite transform")
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(unit_quaternions(quaternion_xyzw))
    out[:3, 3] = t
    return out


@dataclass
class _Edge:
    """One ``parent -> child`` edge: a static transform, or a time series sorted (lazily: a
    message may list thousands of transforms in any order) by stamp, the last one added winning
    a repeated stamp."""

    parent: str
    static: bool = False
    stamps: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    quaternions: list[np.ndarray] = field(default_factory=list)
    _sorted: bool = True
    _static_matrix: np.ndarray | None = None

    def add(self, stamp: int, translation, quaternion) -> None:
        if self.stamps and stamp <= self.stamps[-1]:
            if stamp == self.stamps[-1] and self._sorted:
                self.translations[-1], self.quaternions[-1] = translation, quaternion
                return
            self._sorted = False  # sorted once, before the next lookup: n log n, not n^2
        self.stamps.append(stamp)
        self.translations.append(translation)
        self.quaternions.append(quaternion)

    def settle(self) -> None:
        """Sorts the series by stamp (stable: of a repeated stamp the last added is kept)."""
        if self._sorted:
            return
        order = sorted(range(len(self.stamps)), key=self.stamps.__getitem__)
        keep = [i for n, i in enumerate(order)
                if n + 1 == len(order) or self.stamps[order[n + 1]] != self.stamps[i]]  # fmt: skip
        self.stamps = [self.stamps[i] for i in keep]
        self.translations = [self.translations[i] for i in keep]
        self.quaternions = [self.quaternions[i] for i in keep]
        self._sorted = True

    def at(self, stamp: int, max_gap: int, max_extrapolation: int) -> np.ndarray | None:
        if self.static:
            if self._static_matrix is None:
                self._static_matrix = matrix(self.translations[-1], self.quaternions[-1])
            return self._static_matrix
        self.settle()
        stamps = self.stamps
        k = bisect.bisect_left(stamps, stamp)
        if k < len(stamps) and stamps[k] == stamp:
            return matrix(self.translations[k], self.quaternions[k])
        if k == 0 or k == len(stamps):
            nearest = 0 if k == 0 else len(stamps) - 1
            if abs(stamps[nearest] - stamp) <= max_extrapolation:
                return matrix(self.translations[nearest], self.quaternions[nearest])
            return None
        t0, t1 = stamps[k - 1], stamps[k]
        if t1 - t0 > max_gap:
            return None
        a = (stamp - t0) / (t1 - t0)
        q0, q1 = (unit_quaternions(self.quaternions[i]) for i in (k - 1, k))
        out = np.eye(4)
        out[:3, :3] = quaternion_matrix(slerp(q0, q1, a))
        out[:3, 3] = (1 - a) * np.asarray(self.translations[k - 1]) + a * np.asarray(
            self.translations[k]
        )
        return out


class TfBuffer:
    """Holds every transform of a log and answers ``lookup(target, source, stamp)``."""

    def __init__(self, max_gap: float = 1.0, max_extrapolation: float = 0.05) -> None:
        self._edges: dict[str, _Edge] = {}  # child -> edge to its parent
        self._paths: dict[tuple[str, str], tuple[list[str], list[str]]] = {}  # _up_to_common
        self._ignored: set[tuple[str, str]] = set()  # transforms tf2 would ignore, said once
        # every parent -> child ever given, and where first: a loop among them is one whatever
        # a later transform re-parents (checked as a whole, :meth:`check_loops`)
        self._given: dict[tuple[str, str], str] = {}
        self.max_gap = round(max_gap * 1e9)
        self.max_extrapolation = round(max_extrapolation * 1e9)

    def add(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        translation,
        quaternion,
        static: bool = False,
        where: str = "",
    ) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if parent == child or not parent or not child:  # as tf2 does (TF_SELF_TRANSFORM, ...)
            if (parent, child) not in self._ignored:
                self._ignored.add((parent, child))
                log.warning(
                    "%s: the transform %r -> %r is ignored, as tf2 ignores it (%s)",
                    where, parent, child, "a frame to itself" if parent == child else "no frame",
                )  # fmt: skip
            return
        values = (*translation, *quaternion)
        if len(values) != 7 or not all(math.isfinite(v) for v in values):
            raise InputError(f"{where}: transform {parent} -> {child}: NaN or infinite transform")
        norm = math.sqrt(sum(v * v for v in quaternion))
        if not abs(norm - 1.0) <= QUATERNION_TOLERANCE:  # as unit_quaternions checks, cheaply
            raise InputError(
                f"{where}: transform {parent} -> {child}: quaternion norm {norm:.4f} is far from 1"
            )
        self._given.setdefault((parent, child), where)
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent:
            edge = self._edges[child] = _Edge(parent, static)
            self._paths.clear()  # the tree changed
        if static:
            edge.static = True
            edge.stamps, edge.translations, edge.quaternions = (
                [stamp_ns],
                [translation],
                [quaternion],
            )
            edge._static_matrix = None
        else:
            edge.add(stamp_ns, np.asarray(translation, float), np.asarray(quaternion, float))

    def check_loops(self, where: object) -> None:
        """Refuses a TF in which a frame is its own ancestor through the transforms given, at
        any time and wherever in the tree (a loop on the camera's path was refused, one
        elsewhere or broken up by a later re-parenting processed); names the loop and where
        the transform that closes it came from."""
        children: dict[str, list[str]] = {}
        for parent, kid in self._given:
            children.setdefault(parent, []).append(kid)
        state: dict[str, int] = {}  # 1: on the walk's current path, 2: done
        for start in sorted(children):
            if state.get(start):
                continue
            path, stack = [start], [iter(sorted(children.get(start, ())))]
            state[start] = 1
            while stack:
                child = next(stack[-1], None)
                if child is None:
                    state[path.pop()] = 2
                    stack.pop()
                elif state.get(child) == 1:
                    loop = [*path[path.index(child) :], child]
                    closing = self._given[(path[-1], child)].removeprefix(f"{where} ")
                    raise InputError(
                        f"{where}: the TF has a loop, {' -> '.join(loop)} (each frame the "
                        f"parent of the next; a TF is a tree), closed by {path[-1]} -> "
                        f"{child} ({closing or 'its first transform'})"
                    )
                elif not state.get(child):
                    state[child] = 1
                    path.append(child)
                    stack.append(iter(sorted(children.get(child, ()))))

    @property
    def frames(self) -> set[str]:
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def parent(self, frame: str) -> str | None:
        edge = self._edges.get(frame.lstrip("/"))
        return edge.parent if edge else None

    def path_to_root(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root; an InputError for a loop, or for a chain
        deeper than :data:`MAX_DEPTH` frames."""
        frame = frame.lstrip("/")
        path, seen = [frame], {frame}
        while (parent := self.parent(path[-1])) is not None:
            if parent in seen:
                raise InputError(f"TF tree has a loop through {parent!r}")
            if len(path) >= MAX_DEPTH:
                raise InputError(
                    f"TF chain above {frame!r} is deeper than {MAX_DEPTH} frames (tf2's own "
                    "limit); no robot's is: the TF is not one akfs-log can use"
                )
            path.append(parent)
            seen.add(parent)
        return path

    def root_of(self, frame: str) -> str:
        return self.path_to_root(frame)[-1]

    def _up_to_common(self, target: str, source: str) -> tuple[list[str], list[str]]:
        """The frames from each end up to (not including) their nearest common ancestor."""
        found = self._paths.get((target, source))
        if found is not None:
            return found
        up_source = self.path_to_root(source)
        up_target = self.path_to_root(target)
        at_target = {f: i for i, f in enumerate(up_target)}
        common = next((f for f in up_source if f in at_target), None)
        if common is None:
            raise InputError(
                f"TF has no connection between {target!r} and {source!r} "
                f"(roots {up_target[-1]!r} and {up_source[-1]!r})"
            )
        found = up_target[: at_target[common]], [*up_source[: up_source.index(common)], common]
        self._paths[(target, source)] = found
        return found

    def chain(self, target: str, source: str) -> list[str]:
        """Frames from ``target`` down to ``source`` (inclusive), or an InputError."""
        up_target, up_source = self._up_to_common(target.lstrip("/"), source.lstrip("/"))
        return up_target + list(reversed(up_source))

    def _to_ancestor(self, frames: list[str], stamp_ns: int) -> np.ndarray | None:
        """``T_ancestor_frame`` for the first frame of ``frames`` (each the child of the next)."""
        T = np.eye(4)
        for frame in frames:
            edge = self._edges[frame].at(stamp_ns, self.max_gap, self.max_extrapolation)
            if edge is None:
                return None
            T = edge @ T
        return T

    def lookup(self, target: str, source: str, stamp_ns: int) -> np.ndarray | None:
        """``T_target_source`` at ``stamp_ns`` (maps source coordinates into target), or None
        when a time-varying edge on the way has no data near that stamp."""
        up_target, up_source = self._up_to_common(target.lstrip("/"), source.lstrip("/"))
        with np.errstate(over="ignore", invalid="ignore"):  # a huge transform: checked by users
            T_common_source = self._to_ancestor(up_source[:-1], stamp_ns)
            T_common_target = self._to_ancestor(up_target, stamp_ns)
            if T_common_source is None or T_common_target is None:
                return None
            return np.linalg.inv(T_common_target) @ T_common_source

    def span(self, target: str, source: str) -> tuple[int, int] | None:
        """The stamps over which every moving edge between the two frames has data (None: all
        static, or no overlap)."""
        chain = set(self.chain(target, source))
        moving = [
            self._edges[f]
            for f in chain
            if f in self._edges and self._edges[f].parent in chain and not self._edges[f].static
        ]
        for edge in moving:
            edge.settle()
        if not moving:
            return None
        first = max(e.stamps[0] for e in moving if e.stamps)
        last = min(e.stamps[-1] for e in moving if e.stamps)
        return (first, last) if first <= last else None

    @property
    def moves(self) -> bool:
        """Whether any transform of the log changes over time (not /tf_static only)."""
        return any(not edge.static for edge in self._edges.values())

    def is_static_chain(self, target: str, source: str) -> bool:
        """Whether every edge between the two frames is static."""
        chain = set(self.chain(target, source))
        return all(
            self._edges[f].static
            for f in chain
            if f in self._edges and self._edges[f].parent in chain
        )


def add_transforms(
    tf: TfBuffer, topic: str, schema: str, msg: object, where: str, static_only: bool = False
) -> None:
    """Adds a TF message's transforms (``/tf_static`` topics are static)."""
    static = topic.endswith("tf_static")
    if static_only and not static:
        return
    for t in as_transforms(schema, msg, where):
        tf.add(t.parent, t.child, t.stamp_ns, t.translation, t.rotation, static=static, where=where)


def registration_for(
    info: CalibrationMsg | None,
    topic: str,
    depth_frame: str,
    color_camera: CameraModel,
    color_frame: str,
    tf: TfBuffer,
    where: str,
) -> Registration:
    """The registration of a depth camera whose first camera info (of ``topic``) is ``info``,
    into ``color_camera`` (optical frame ``color_frame``), with the transform between the two
    frames from ``tf``; an InputError naming both frames where the TF has none."""
    if info is None:
        raise InputError(f"{where}: its camera-info topic {topic} has no messages")
    depth_frame = (info.frame_id or depth_frame).lstrip("/")
    color_frame = color_frame.lstrip("/")
    T = None
    if depth_frame in tf.frames and color_frame in tf.frames:
        try:
            T = tf.lookup(color_frame, depth_frame, info.stamp_ns)
        except InputError:
            T = None
    if T is None:
        raise InputError(
            f"{where} is in frame {depth_frame!r}, not the colour camera's {color_frame!r}, and "
            "the TF has no transform between the two (usually on /tf_static) to register it with"
        )
    return Registration(camera_of(info, where), color_camera, T)
