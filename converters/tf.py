"""A TF buffer: transforms between named frames over time, as ROS's tf2 defines them.

Each edge ``parent -> child`` holds either one static transform (``/tf_static``, valid at all
times) or a time series (``/tf``), interpolated at lookup time (linear translation, SLERP
rotation) and never extrapolated beyond ``max_extrapolation``. A lookup chains edges through the
tree from the target frame up to the source frame's common ancestor. Transforms are
``T_parent_child``: they map child-frame coordinates into the parent frame.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import quaternion_matrix, slerp, unit_quaternions

from .messages import as_transforms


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
    parent: str
    static: bool = False
    stamps: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    quaternions: list[np.ndarray] = field(default_factory=list)

    def add(self, stamp: int, translation, quaternion) -> None:
        if self.stamps and stamp <= self.stamps[-1]:
            if stamp == self.stamps[-1]:
                self.translations[-1], self.quaternions[-1] = translation, quaternion
                return
            k = bisect.bisect_left(self.stamps, stamp)
            if k < len(self.stamps) and self.stamps[k] == stamp:
                self.translations[k], self.quaternions[k] = translation, quaternion
                return
            self.stamps.insert(k, stamp)
            self.translations.insert(k, translation)
            self.quaternions.insert(k, quaternion)
            return
        self.stamps.append(stamp)
        self.translations.append(translation)
        self.quaternions.append(quaternion)

    def at(self, stamp: int, max_gap: int, max_extrapolation: int) -> np.ndarray | None:
        if self.static:
            return matrix(self.translations[-1], self.quaternions[-1])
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
        try:
            matrix(translation, quaternion)  # validates
        except ValueError as exc:
            raise InputError(f"{where}: transform {parent} -> {child}: {exc}") from None
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent:
            edge = self._edges[child] = _Edge(parent, static)
        if static:
            edge.static = True
            edge.stamps, edge.translations, edge.quaternions = (
                [stamp_ns],
                [translation],
                [quaternion],
            )
        else:
            edge.add(stamp_ns, np.asarray(translation, float), np.asarray(quaternion, float))

    @property
    def frames(self) -> set[str]:
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def parent(self, frame: str) -> str | None:
        edge = self._edges.get(frame.lstrip("/"))
        return edge.parent if edge else None

    def path_to_root(self, frame: str) -> list[str]:
        frame = frame.lstrip("/")
        path = [frame]
        while (parent := self.parent(path[-1])) is not None:
            if parent in path:
                raise InputError(f"TF tree has a loop through {parent!r}")
            path.append(parent)
        return path

    def root_of(self, frame: str) -> str:
        return self.path_to_root(frame)[-1]

    def _up_to_common(self, target: str, source: str) -> tuple[list[str], list[str]]:
        """The frames from each end up to (not including) their nearest common ancestor."""
        up_source = self.path_to_root(source)
        up_target = self.path_to_root(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            raise InputError(
                f"TF has no connection between {target!r} and {source!r} "
                f"(roots {up_target[-1]!r} and {up_source[-1]!r})"
            )
        return up_target[: up_target.index(common)], [*up_source[: up_source.index(common)], common]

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
        T_common_source = self._to_ancestor(up_source[:-1], stamp_ns)
        T_common_target = self._to_ancestor(up_target, stamp_ns)
        if T_common_source is None or T_common_target is None:
            return None
        return np.linalg.inv(T_common_target) @ T_common_source

    def span(self, target: str, source: str) -> tuple[int, int] | None:
        """The stamps over which every moving edge between the two frames has data (None: all
        static, or no overlap)."""
        chain = self.chain(target, source)
        moving = [
            self._edges[f]
            for f in chain
            if f in self._edges and self._edges[f].parent in chain and not self._edges[f].static
        ]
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
        chain = self.chain(target, source)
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
