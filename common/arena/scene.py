"""`SceneBuffers`: the geometry of a batch of worlds in padded per-env arrays, for the batched laser
and the semantic inputs (`VectorArena`).

Static geometry is written once per episode (`write`); each world's movers then write their positions
straight into their rows of `circles` (`ArenaWorld.bind_mover_buffer`), so reading the scene costs no
copy per step. Hand-made scenarios with more shapes than the stage's make the arrays grow.
"""

from __future__ import annotations

import numpy as np

from common.arena.world import MOVER_CODE, ArenaWorld


class SceneBuffers:
    """Padded geometry of `len(worlds)` worlds, env i in row i.

    Attributes: `segments` (N, S, 4) [x1, y1, x2, y2] and `seg_counts` (N,) (walls, polygon edges);
    `circles` (N, C, 3) [cx, cy, r] and `circ_counts` (N,) (static circles first, then the movers);
    `human_mask`, `robot_mask` (N, C) bool: which circle slots hold a human or another robot;
    `has_semantic_movers`: whether any world so far had one (else their clearances need no maths).
    """

    def __init__(self, worlds: list[ArenaWorld], segments: int, circles: int, semantic: bool):
        n = len(worlds)
        self.worlds = worlds
        self.segments = np.zeros((n, segments, 4), dtype=np.float64)
        self.seg_counts = np.zeros(n, dtype=np.int64)
        self.circles = np.zeros((n, max(1, circles), 3), dtype=np.float64)
        self.circ_counts = np.zeros(n, dtype=np.int64)
        self.human_mask = np.zeros(self.circles.shape[:2], dtype=bool)
        self.robot_mask = np.zeros(self.circles.shape[:2], dtype=bool)
        self.has_semantic_movers = semantic

    def write(self, i: int) -> None:
        """Write world i's freshly loaded scenario into row i and bind its movers to it."""
        world = self.worlds[i]
        segments, n_static_circles = world.static_segments, len(world.static_circles)
        n_seg, n_movers = len(segments), len(world.mover_circles)
        self._ensure_capacity(n_seg, n_static_circles + n_movers)
        self.segments[i, :n_seg] = segments
        self.seg_counts[i] = n_seg
        self.circles[i, :n_static_circles] = world.static_circles
        world.bind_mover_buffer(self.circles[i, n_static_circles : n_static_circles + n_movers])
        self.circ_counts[i] = n_static_circles + n_movers
        self.human_mask[i] = False
        self.robot_mask[i] = False
        movers = slice(n_static_circles, n_static_circles + n_movers)
        self.human_mask[i, movers] = world.mover_codes == MOVER_CODE["human"]
        self.robot_mask[i, movers] = world.mover_codes == MOVER_CODE["robot"]
        if n_movers and (self.human_mask[i].any() or self.robot_mask[i].any()):
            self.has_semantic_movers = True

    def _ensure_capacity(self, n_segments: int, n_circles: int) -> None:
        """Grow the padded arrays (only hand-made scenarios can need it); re-binds every world's movers."""
        n, seg_capacity, _ = self.segments.shape
        circ_capacity = self.circles.shape[1]
        if n_segments <= seg_capacity and n_circles <= circ_capacity:
            return
        segments = np.zeros((n, max(seg_capacity, n_segments), 4), dtype=np.float64)
        segments[:, :seg_capacity] = self.segments
        circles = np.zeros((n, max(circ_capacity, n_circles), 3), dtype=np.float64)
        circles[:, :circ_capacity] = self.circles
        for name in ("human_mask", "robot_mask"):
            mask = np.zeros(circles.shape[:2], dtype=bool)
            mask[:, :circ_capacity] = getattr(self, name)
            setattr(self, name, mask)
        self.segments, self.circles = segments, circles
        for i, world in enumerate(self.worlds):
            if world.scenario is not None:
                start = len(world.static_circles)
                world.bind_mover_buffer(circles[i, start : start + len(world.mover_circles)])
