"""The global planner of the traditional stack: an occupancy grid of the STATIC world and A*.

The grid is the "pre-built map" of the Turtlebot3 navigation stack: it is made from the scenario's
static obstacles and walls (the arena's border, or a corridor's, a rooms plan's, a map's wall segments)
before the run, never from the movers. Like a ROS costmap it
has two layers derived from the exact distance of every cell centre to the nearest static shape:

- lethal: distance < robot radius (the robot's centre cannot be there);
- inflated: distance < robot radius + inflation; passable, at an extra cost falling linearly from
  `inflation_cost` at the inscribed radius to 0 at the inflation edge, so paths keep away from walls
  without closing narrow passages.

A* searches the 8-connected grid (no corner cutting between two lethal cells); the raw cell path is
then pruned by line of sight (a straight segment replaces cells it can skip without entering a lethal
or costlier cell), so the local planner follows a few straight legs rather than a staircase.
Extra obstacles seen by the laser can be marked on a copy of the grid (`with_points`) for replanning.

The layers, the marking, A* and the pruning are compiled (numba, cached next to this file), with the
arithmetic and the tie-breaking of the numpy and pure-Python code they replaced (issue 18): the same grids,
cells and paths bit for bit (tests/deploy/test_global_planner.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from common.geometry import segment_distances

_SQRT2 = math.sqrt(2.0)
# The 8 moves (row step, column step, length) in the order A* tries them.
_MOVES_DI = np.array([1, -1, 0, 0, 1, 1, -1, -1])
_MOVES_DJ = np.array([0, 0, 1, -1, 1, -1, 1, -1])
_MOVES_STEP = np.array([1.0, 1.0, 1.0, 1.0, _SQRT2, _SQRT2, _SQRT2, _SQRT2])


@dataclass(frozen=True)
class PlanResult:
    """A global plan: `path` (K, 2) world points from start to goal, or empty with a reason."""

    path: np.ndarray
    reason: str  # "ok", "no path", "goal in obstacle", "start in obstacle", "outside map"
    cost: float = math.inf

    @property
    def ok(self) -> bool:
        return self.reason == "ok"


def _inside_polygon(px: np.ndarray, py: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Even-odd rule point-in-polygon for arrays of points."""
    inside = np.zeros(px.shape, dtype=bool)
    n = len(vertices)
    for i in range(n):
        x1, y1 = vertices[i]
        x2, y2 = vertices[(i + 1) % n]
        crosses = (y1 > py) != (y2 > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (px < x_at)
    return inside


class GlobalPlanner:
    """An inflated occupancy grid of the static world with A* on it.

    Cells are indexed [row = y, col = x]; cell (i, j) has its centre at
    (x_min + (j + 0.5) * resolution, y_min + (i + 0.5) * resolution).
    """

    def __init__(self, distance: np.ndarray, origin: tuple[float, float], resolution: float,
                 robot_radius: float, inflation: float, inflation_cost: float = 5.0):
        self.distance = distance  # (H, W) distance of each cell centre to the nearest static shape
        self.origin = (float(origin[0]), float(origin[1]))
        self.resolution = float(resolution)
        self.robot_radius = float(robot_radius)
        self.inflation = float(inflation)
        self.inflation_cost = float(inflation_cost)
        self.lethal, self.cell_cost = _costs(np.asarray(distance, dtype=np.float64), self.robot_radius,
                                             self.inflation, self.inflation_cost)

    # ---- construction ------------------------------------------------------------------------
    @classmethod
    def from_geometry(cls, bounds: tuple[float, float, float, float], polygons: list, circles: list,
                      resolution: float, robot_radius: float, inflation: float,
                      inflation_cost: float = 5.0, walls: list = ()) -> GlobalPlanner:
        """Grid over `bounds` (x_min, y_min, x_max, y_max), walls on the bounds' border; `polygons` are
        vertex lists [[x, y], ...], `circles` are [cx, cy, r], `walls` further segments [x1, y1, x2, y2]."""
        x_min, y_min, x_max, y_max = (float(b) for b in bounds)
        if not (x_max > x_min and y_max > y_min and resolution > 0):
            raise ValueError(f"bad map bounds {bounds} or resolution {resolution}")
        cols = int(math.ceil((x_max - x_min) / resolution))
        rows = int(math.ceil((y_max - y_min) / resolution))
        xs = x_min + (np.arange(cols) + 0.5) * resolution
        ys = y_min + (np.arange(rows) + 0.5) * resolution
        px, py = np.meshgrid(xs, ys)  # (rows, cols)
        walls = np.array([[x_min, y_min, x_max, y_min], [x_max, y_min, x_max, y_max],
                          [x_max, y_max, x_min, y_max], [x_min, y_max, x_min, y_min], *walls], dtype=np.float64)
        distance = segment_distances(px, py, walls)
        for poly in polygons:
            v = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
            if len(v) < 2:
                continue
            edges = np.concatenate([v, np.roll(v, -1, axis=0)], axis=1)
            d = segment_distances(px, py, edges)
            if len(v) >= 3:
                d = np.where(_inside_polygon(px, py, v), 0.0, d)
            distance = np.minimum(distance, d)
        for cx, cy, r in (np.asarray(c, dtype=np.float64) for c in circles):
            distance = np.minimum(distance, np.maximum(np.hypot(px - cx, py - cy) - r, 0.0))
        return cls(distance, (x_min, y_min), resolution, robot_radius, inflation, inflation_cost)

    @classmethod
    def from_scenario(cls, scenario, resolution: float, robot_radius: float, inflation: float,
                      inflation_cost: float = 5.0) -> GlobalPlanner:
        """The pre-built map of a `common.arena.scenario.Scenario`: its walls and static obstacles only."""
        bounds, polygons, circles, walls = static_geometry(scenario)
        return cls.from_geometry(bounds, polygons, circles, resolution, robot_radius, inflation, inflation_cost,
                                 walls)

    def with_points(self, points: np.ndarray, radius: float) -> GlobalPlanner:
        """A copy with extra obstacles (e.g. laser hits in the map frame) of `radius` marked on it."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not len(points):
            return self
        reach = self.robot_radius + self.inflation + radius
        distance = _marked(self.distance, self.origin[0], self.origin[1], self.resolution, points, float(radius), reach)
        return type(self)(distance, self.origin, self.resolution, self.robot_radius, self.inflation,
                          self.inflation_cost)

    # ---- coordinates ---------------------------------------------------------------------------
    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        j = int(math.floor((x - self.origin[0]) / self.resolution))
        i = int(math.floor((y - self.origin[1]) / self.resolution))
        rows, cols = self.distance.shape
        if 0 <= i < rows and 0 <= j < cols:
            return i, j
        return None

    def centre_of(self, i: int, j: int) -> tuple[float, float]:
        return (self.origin[0] + (j + 0.5) * self.resolution, self.origin[1] + (i + 0.5) * self.resolution)

    # ---- planning ------------------------------------------------------------------------------
    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> PlanResult:
        """A* from `start` to `goal` (world x, y). The first and last points are start and goal
        themselves. A start inside a lethal cell (e.g. the robot grazing an obstacle) starts from the
        nearest free cell; a goal inside one cannot be planned to ("goal in obstacle")."""
        s = self.cell_of(*start)
        g = self.cell_of(*goal)
        if s is None or g is None:
            return PlanResult(np.empty((0, 2)), "outside map")
        if self.lethal[g]:
            return PlanResult(np.empty((0, 2)), "goal in obstacle")
        if self.lethal[s]:
            free = np.argwhere(~self.lethal)
            if not len(free):
                return PlanResult(np.empty((0, 2)), "start in obstacle")
            s = tuple(free[np.argmin(np.hypot(free[:, 0] - s[0], free[:, 1] - s[1]))])
        cells = _astar(self.cell_cost, self.lethal, int(s[0]), int(s[1]), int(g[0]), int(g[1]))
        if not len(cells):
            return PlanResult(np.empty((0, 2)), "no path")
        pruned = cells[_prune(self.cell_cost, cells)].tolist()
        points = [start] + [self.centre_of(i, j) for i, j in pruned[1:-1]] + [goal]
        path = np.asarray(points, dtype=np.float64)
        return PlanResult(path, "ok", _path_cost(self.cell_cost, cells) * self.resolution)


@njit(cache=True)
def _costs(distance: np.ndarray, robot_radius: float, inflation: float,
           inflation_cost: float) -> tuple[np.ndarray, np.ndarray]:
    """The two layers of the grid from each cell's distance: lethal (closer than the robot radius) and
    the cell cost (inf where lethal, 1 + `inflation_cost` * the inflation excess in [0, 1] elsewhere)."""
    lethal = np.empty(distance.shape, dtype=np.bool_)
    cost = np.empty(distance.shape)
    for i in range(distance.shape[0]):
        for j in range(distance.shape[1]):
            lethal[i, j] = distance[i, j] < robot_radius
            excess = 0.0
            if inflation > 0:
                excess = min(max((robot_radius + inflation - distance[i, j]) / inflation, 0.0), 1.0)
            cost[i, j] = np.inf if lethal[i, j] else 1.0 + inflation_cost * excess
    return lethal, cost


@njit(cache=True)
def _marked(distance: np.ndarray, x_min: float, y_min: float, res: float, points: np.ndarray, radius: float,
            reach: float) -> np.ndarray:
    """A copy of `distance` with discs of `radius` at `points` (P, 2): every cell centre within `reach` of a
    point's cell centre takes the distance to that disc (taken between cell centres) where it is nearer.
    Points sharing a cell mark the same disc: each cell of the map is marked around once."""
    rows, cols = distance.shape
    marked = distance.copy()
    k = int(math.ceil(reach / res)) + 1
    stencil = np.empty((2 * k + 1, 2 * k + 1))
    for di in range(-k, k + 1):
        for dj in range(-k, k + 1):
            stencil[di + k, dj + k] = max(math.hypot(di, dj) * res - radius, 0.0)
    seen = np.zeros((rows, cols), dtype=np.bool_)  # the map's cells already marked around
    for p in range(len(points)):
        ci = int(math.floor((points[p, 1] - y_min) / res))
        cj = int(math.floor((points[p, 0] - x_min) / res))
        if 0 <= ci < rows and 0 <= cj < cols:
            if seen[ci, cj]:
                continue
            seen[ci, cj] = True
        for di in range(-k, k + 1):
            for dj in range(-k, k + 1):
                i, j = ci + di, cj + dj
                value = stencil[di + k, dj + k]
                if 0 <= i < rows and 0 <= j < cols and value < reach:
                    marked[i, j] = min(marked[i, j], value)
    return marked


# ---- compiled search ------------------------------------------------------------------------------
# The open list of `_astar`: a binary min-heap of (f, d, cell) ordered lexicographically, the cell as its
# row-major index (i * cols + j, which orders as (i, j) does), as Python's heapq ordered the tuples
# (f, d, (i, j)) the search was first written with; entries with equal keys are the same cell at the same
# cost, so any heap pops the same sequence and ties break as they always did.


@njit(cache=True)
def _before(f: np.ndarray, d: np.ndarray, cell: np.ndarray, a: int, b: int) -> bool:
    if f[a] != f[b]:
        return f[a] < f[b]
    if d[a] != d[b]:
        return d[a] < d[b]
    return cell[a] < cell[b]


@njit(cache=True)
def _swap(f: np.ndarray, d: np.ndarray, cell: np.ndarray, a: int, b: int) -> None:
    f[a], f[b] = f[b], f[a]
    d[a], d[b] = d[b], d[a]
    cell[a], cell[b] = cell[b], cell[a]


@njit(cache=True)
def _astar(cost: np.ndarray, lethal: np.ndarray, si: int, sj: int, gi: int, gj: int) -> np.ndarray:
    """8-connected A* from cell (si, sj) to (gi, gj) on `cost` (inf where lethal), no corner cutting past
    a lethal cell, the octile heuristic: the cells of the cheapest path (K, 2), (0, 2) when there is none.
    A move costs its length times the mean of its two cells' costs."""
    rows, cols = cost.shape
    best = np.full(rows * cols, np.inf)
    parent = np.full(rows * cols, -1)
    closed = np.zeros(rows * cols, dtype=np.bool_)
    # Every push follows a strict improvement, each closed cell improves at most its 8 neighbours: at most
    # 8 * cells + 1 entries (allocated, not touched, so only the pages used cost anything).
    capacity = 8 * rows * cols + 1
    f = np.empty(capacity)
    d = np.empty(capacity)
    cell = np.empty(capacity, dtype=np.int64)
    f[0], d[0], cell[0] = _octile(si, sj, gi, gj), 0.0, si * cols + sj
    size = 1
    best[si * cols + sj] = 0.0
    goal = gi * cols + gj
    while size:
        here, dist = cell[0], d[0]
        size -= 1  # pop: the last entry to the root, sifted down
        f[0], d[0], cell[0] = f[size], d[size], cell[size]
        k = 0
        while True:
            child = 2 * k + 1
            if child >= size:
                break
            if child + 1 < size and _before(f, d, cell, child + 1, child):
                child += 1
            if not _before(f, d, cell, child, k):
                break
            _swap(f, d, cell, k, child)
            k = child
        if closed[here]:
            continue
        if here == goal:
            length = 1
            while parent[here] >= 0:
                here = parent[here]
                length += 1
            path = np.empty((length, 2), dtype=np.int64)
            here = goal
            for m in range(length - 1, -1, -1):
                path[m, 0], path[m, 1] = here // cols, here % cols
                here = parent[here]
            return path
        closed[here] = True
        i, j = here // cols, here % cols
        for n in range(8):
            di, dj, step = _MOVES_DI[n], _MOVES_DJ[n], _MOVES_STEP[n]
            ni, nj = i + di, j + dj
            if not (0 <= ni < rows and 0 <= nj < cols) or lethal[ni, nj]:
                continue
            if di != 0 and dj != 0 and (lethal[i, nj] or lethal[ni, j]):
                continue  # no corner cutting past a lethal cell
            nd = dist + step * 0.5 * (cost[i, j] + cost[ni, nj])
            there = ni * cols + nj
            if nd < best[there]:
                best[there] = nd
                parent[there] = here
                f[size], d[size], cell[size] = nd + _octile(ni, nj, gi, gj), nd, there
                k = size
                size += 1
                while k > 0:  # push: sifted up
                    up = (k - 1) // 2
                    if not _before(f, d, cell, k, up):
                        break
                    _swap(f, d, cell, k, up)
                    k = up
    return np.empty((0, 2), dtype=np.int64)


@njit(cache=True)
def _octile(i: int, j: int, gi: int, gj: int) -> float:
    """The octile distance to the goal: admissible for unit-cost 8-connected moves."""
    di, dj = abs(i - gi), abs(j - gj)
    return float(di + dj) + (_SQRT2 - 2.0) * float(min(di, dj))


@njit(cache=True)
def _line_ok(cost: np.ndarray, ai: int, aj: int, bi: int, bj: int) -> bool:
    """The straight segment between two cell centres stays out of lethal cells and never enters a cell
    costlier than both ends (so pruning does not cut through the inflated margin). The segment is
    sampled at twice the cells it spans, each sample rounded to its cell as numpy's
    rint(linspace(a, b, n + 1)) does (the arithmetic of the numpy check this replaced)."""
    n = int(max(abs(bi - ai), abs(bj - aj)) * 2) + 1
    limit = max(cost[ai, aj], cost[bi, bj]) + 1e-9
    step_i = (bi - ai) / n
    step_j = (bj - aj) / n
    for k in range(n + 1):
        if k == n:
            ii, jj = bi, bj
        else:
            ii = int(np.rint(k * step_i + ai)) if step_i != 0.0 else ai
            jj = int(np.rint(k * step_j + aj)) if step_j != 0.0 else aj
        c = cost[ii, jj]
        if not (math.isfinite(c) and c <= limit):
            return False
    return True


@njit(cache=True)
def _prune(cost: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight pruning of a cell path (K, 2): from each kept cell jump to the farthest
    visible one. The indices of the kept cells, the first and last included."""
    count = len(cells)
    if count <= 2:
        return np.arange(count)
    kept = [0]
    k = 0
    while k < count - 1:
        nxt = k + 1
        for m in range(count - 1, k + 1, -1):
            if _line_ok(cost, cells[k, 0], cells[k, 1], cells[m, 0], cells[m, 1]):
                nxt = m
                break
        kept.append(nxt)
        k = nxt
    return np.array(kept)


@njit(cache=True)
def _path_cost(cost: np.ndarray, cells: np.ndarray) -> float:
    """The summed move costs of a cell path (in cells; times the resolution for metres)."""
    total = 0.0
    for m in range(len(cells) - 1):
        i, j, k, n = cells[m, 0], cells[m, 1], cells[m + 1, 0], cells[m + 1, 1]
        step = _SQRT2 if i != k and j != n else (1.0 if i != k or j != n else 0.0)
        total += step * 0.5 * (cost[i, j] + cost[k, n])
    return total


def static_geometry(scenario) -> tuple[tuple[float, float, float, float], list, list, list]:
    """(bounds, polygons, circles, walls) of a scenario's static world, read from its JSON form so that
    this module only depends on the documented fields of `Scenario.to_dict()`."""
    data = scenario.to_dict() if hasattr(scenario, "to_dict") else dict(scenario)
    half = float(data["size"]) / 2.0 if "bounds" not in data else None
    bounds = tuple(data["bounds"]) if half is None else (-half, -half, half, half)
    polygons: list = []
    circles: list = []
    for obstacle in data.get("obstacles", data.get("static_obstacles", [])):
        if "vertices" in obstacle:
            polygons.append(obstacle["vertices"])
        elif "radius" in obstacle:
            centre = obstacle.get("center", obstacle.get("centre"))
            circles.append([centre[0], centre[1], obstacle["radius"]])
    return bounds, polygons, circles, [list(wall) for wall in data.get("walls", [])]


def path_length(path: np.ndarray) -> float:
    """Length [m] of a polyline (K, 2)."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    return float(np.hypot(*np.diff(path, axis=0).T).sum()) if len(path) > 1 else 0.0
