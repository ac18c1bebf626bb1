"""Global planner: occupancy grid of the static world, A*, pruning, failures; the compiled search plans
as the pure-Python one did (`ReferencePlanner`), cell for cell, on random grids and on nav's own replans."""

import heapq
import math

import numpy as np

from common.arena.scenario import Scenario
from common.config import Config
from deploy.baselines.controllers import NavController
from deploy.baselines.global_planner import _SQRT2, GlobalPlanner, PlanResult, _astar, _prune, path_length
from deploy.evaluation.direct import run_direct
from deploy.evaluation.protocol import seeded_protocol


def _is_free(gp: GlobalPlanner, x: float, y: float) -> bool:
    """A point on the map outside every lethal cell."""
    cell = gp.cell_of(x, y)
    return cell is not None and not gp.lethal[cell]


# ---- the reference: the pure-Python search the compiled one replaced (issue 18) ---------------------
_NEIGHBOURS = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
               (1, 1, _SQRT2), (1, -1, _SQRT2), (-1, 1, _SQRT2), (-1, -1, _SQRT2))


class ReferencePlanner(GlobalPlanner):
    """`GlobalPlanner` with the layers, the marking and the search as they were: the costs and the laser hits
    marked with numpy, A* on heapq and dicts, pruning with numpy segments."""

    def __init__(self, distance: np.ndarray, origin: tuple[float, float], resolution: float,
                 robot_radius: float, inflation: float, inflation_cost: float = 5.0):
        super().__init__(distance, origin, resolution, robot_radius, inflation, inflation_cost)
        self.lethal = distance < robot_radius
        if inflation > 0:
            excess = np.clip((robot_radius + inflation - distance) / inflation, 0.0, 1.0)
        else:
            excess = np.zeros_like(distance)
        self.cell_cost = np.where(self.lethal, np.inf, 1.0 + inflation_cost * excess)

    def with_points(self, points: np.ndarray, radius: float) -> GlobalPlanner:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not len(points):
            return self
        rows, cols = self.distance.shape
        res = self.resolution
        reach = self.robot_radius + self.inflation + radius
        cells = np.unique(np.floor((points - np.asarray(self.origin)) / res).astype(np.int64), axis=0)
        k = int(math.ceil(reach / res)) + 1
        di, dj = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
        di, dj = di.ravel(), dj.ravel()
        ii = cells[:, 1:2] + di[None, :]
        jj = cells[:, 0:1] + dj[None, :]
        values = np.maximum(np.hypot(di, dj)[None, :] * res - radius, 0.0) + np.zeros_like(ii, dtype=np.float64)
        inside = (ii >= 0) & (ii < rows) & (jj >= 0) & (jj < cols) & (values < reach)
        distance = self.distance.copy()
        np.minimum.at(distance, (ii[inside], jj[inside]), values[inside])
        return ReferencePlanner(distance, self.origin, self.resolution, self.robot_radius, self.inflation,
                                self.inflation_cost)

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> PlanResult:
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
        cells = self._astar(s, g)
        if cells is None:
            return PlanResult(np.empty((0, 2)), "no path")
        pruned = self._prune(cells)
        points = [start] + [self.centre_of(i, j) for i, j in pruned[1:-1]] + [goal]
        path = np.asarray(points, dtype=np.float64)
        return PlanResult(path, "ok", float(self._path_cost(cells)))

    def _astar(self, s: tuple[int, int], g: tuple[int, int]) -> list[tuple[int, int]] | None:
        rows, cols = self.cell_cost.shape
        cost = self.cell_cost
        lethal = self.lethal
        best = {s: 0.0}
        parent: dict[tuple[int, int], tuple[int, int]] = {}
        gi, gj = g

        def h(i: int, j: int) -> float:  # octile distance: admissible for unit-cost 8-connected moves
            di, dj = abs(i - gi), abs(j - gj)
            return (di + dj) + (_SQRT2 - 2.0) * min(di, dj)

        heap = [(h(*s), 0.0, s)]
        closed = set()
        while heap:
            _, d, cell = heapq.heappop(heap)
            if cell in closed:
                continue
            if cell == g:
                path = [cell]
                while cell in parent:
                    cell = parent[cell]
                    path.append(cell)
                return path[::-1]
            closed.add(cell)
            i, j = cell
            for di, dj, step in _NEIGHBOURS:
                ni, nj = i + di, j + dj
                if not (0 <= ni < rows and 0 <= nj < cols) or lethal[ni, nj]:
                    continue
                if di and dj and (lethal[i, nj] or lethal[ni, j]):
                    continue  # no corner cutting past a lethal cell
                nd = d + step * 0.5 * (cost[i, j] + cost[ni, nj])
                if nd < best.get((ni, nj), math.inf):
                    best[(ni, nj)] = nd
                    parent[(ni, nj)] = cell
                    heapq.heappush(heap, (nd + h(ni, nj), nd, (ni, nj)))
        return None

    def _path_cost(self, cells: list[tuple[int, int]]) -> float:
        total = 0.0
        for (i, j), (k, m) in zip(cells, cells[1:], strict=False):
            total += math.hypot(k - i, m - j) * 0.5 * (self.cell_cost[i, j] + self.cell_cost[k, m])
        return total * self.resolution

    def _line_ok(self, a: tuple[int, int], b: tuple[int, int]) -> bool:
        """The straight segment between two cell centres stays out of lethal cells and never enters
        a cell costlier than both ends (so pruning does not cut through the inflated margin)."""
        n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1])) * 2) + 1
        ii = np.rint(np.linspace(a[0], b[0], n + 1)).astype(int)
        jj = np.rint(np.linspace(a[1], b[1], n + 1)).astype(int)
        c = self.cell_cost[ii, jj]
        limit = max(self.cell_cost[a], self.cell_cost[b]) + 1e-9
        return bool(np.all(np.isfinite(c)) and np.all(c <= limit))

    def _prune(self, cells: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """Greedy line-of-sight pruning: from each kept cell jump to the farthest visible one."""
        if len(cells) <= 2:
            return cells
        kept = [cells[0]]
        k = 0
        while k < len(cells) - 1:
            nxt = k + 1
            for m in range(len(cells) - 1, k + 1, -1):
                if self._line_ok(cells[k], cells[m]):
                    nxt = m
                    break
            kept.append(cells[nxt])
            k = nxt
        return kept


WALL = [[-0.05, -2.0], [0.05, -2.0], [0.05, 1.0], [-0.05, 1.0]]  # leaves a gap at the top


def test_plan_goes_around_a_wall_and_keeps_out_of_lethal_cells():
    gp = GlobalPlanner.from_geometry((-2, -2, 2, 2), [WALL], [], 0.05, robot_radius=0.11, inflation=0.05)
    result = gp.plan((-1.0, 0.0), (1.0, 0.0))
    assert result.ok
    assert result.path[0].tolist() == [-1.0, 0.0] and result.path[-1].tolist() == [1.0, 0.0]
    assert result.path[:, 1].max() > 1.0 + 0.11  # over the wall's end
    assert path_length(result.path) < 4.5
    # Every point along the pruned path is on a non-lethal cell.
    for a, b in zip(result.path[:-1], result.path[1:], strict=True):
        for t in np.linspace(0, 1, 50):
            assert _is_free(gp, *(a + t * (b - a)))


def test_walled_in_goal_has_no_path_and_goal_in_obstacle_is_named():
    ring = [[[0.5, -0.5], [1.5, -0.5], [1.5, -0.4], [0.5, -0.4]], [[0.5, 0.4], [1.5, 0.4], [1.5, 0.5], [0.5, 0.5]],
            [[0.5, -0.5], [0.6, -0.5], [0.6, 0.5], [0.5, 0.5]], [[1.4, -0.5], [1.5, -0.5], [1.5, 0.5], [1.4, 0.5]]]
    gp = GlobalPlanner.from_geometry((-2, -2, 2, 2), ring, [[-1.0, 1.0, 0.3]], 0.05, 0.11, 0.05)
    assert gp.plan((-1.0, 0.0), (1.0, 0.0)).reason == "no path"
    assert gp.plan((-1.0, 0.0), (-1.0, 1.0)).reason == "goal in obstacle"
    assert gp.plan((-1.0, 0.0), (3.0, 0.0)).reason == "outside map"


def test_from_scenario_uses_static_obstacles_only():
    scenario = Scenario.from_dict({
        "size": 4.0, "obstacles": [{"kind": "circle", "center": [0.0, 0.0], "radius": 0.3}],
        "movers": [{"kind": "human", "radius": 0.2, "position": [1.0, 1.0], "heading": 0.0, "speed": 0.1,
                    "seed": 1}],
        "robot_pose": [-1.0, 0.0, 0.0], "goal": [1.0, 0.0]})
    gp = GlobalPlanner.from_scenario(scenario, 0.05, 0.11, 0.05)
    assert not _is_free(gp, 0.0, 0.0) and not _is_free(gp, 0.35, 0.0)
    assert _is_free(gp, 1.0, 1.0)  # the human is not on the pre-built map
    assert not _is_free(gp, -1.95, 0.0)  # walls are
    marked = gp.with_points(np.array([[1.0, 1.0]]), 0.05)
    assert not _is_free(marked, 1.0, 1.0) and _is_free(gp, 1.0, 1.0)


def _random_planner(rng: np.random.Generator, rows: int, cols: int, kind: int) -> GlobalPlanner:
    """A grid of one of three kinds: uniform cost (every path ties with its mirror images), a few levels
    of cost (ties between unlike paths), or a smooth random field; lethal blobs on all of them."""
    if kind == 0:
        distance = np.full((rows, cols), 1.0)
    elif kind == 1:
        distance = 0.11 + 0.025 * rng.integers(0, 3, (rows, cols))
    else:
        distance = 0.11 + 0.1 * rng.random((rows, cols))
    for _ in range(rng.integers(0, 6)):
        i, j, r = rng.integers(0, rows), rng.integers(0, cols), rng.integers(1, 4)
        distance[max(i - r, 0):i + r, max(j - r, 0):j + r] = 0.0
    return GlobalPlanner(distance, (0.0, 0.0), 0.05, robot_radius=0.11, inflation=0.05)


def _same_plan(result: PlanResult, reference: PlanResult) -> None:
    assert result.reason == reference.reason
    np.testing.assert_array_equal(result.path, reference.path)
    assert result.cost == reference.cost or not result.ok


def test_compiled_search_plans_the_reference_cells_on_random_grids():
    rng = np.random.default_rng(11)
    found = 0
    for case in range(150):
        rows, cols = int(rng.integers(2, 40)), int(rng.integers(2, 40))
        gp = _random_planner(rng, rows, cols, case % 3)
        ref = ReferencePlanner(gp.distance, gp.origin, gp.resolution, gp.robot_radius, gp.inflation)
        np.testing.assert_array_equal(gp.lethal, ref.lethal)
        np.testing.assert_array_equal(gp.cell_cost, ref.cell_cost)
        for _ in range(4):
            s = (int(rng.integers(0, rows)), int(rng.integers(0, cols)))
            g = (int(rng.integers(0, rows)), int(rng.integers(0, cols)))
            if gp.lethal[s] or gp.lethal[g]:
                continue
            cells = _astar(gp.cell_cost, gp.lethal, *s, *g)
            expected = ref._astar(s, g)
            if expected is None:
                assert len(cells) == 0
                continue
            found += 1
            assert [tuple(c) for c in cells.tolist()] == expected
            assert [tuple(c) for c in cells[_prune(gp.cell_cost, cells)].tolist()] == ref._prune(expected)
            start, goal = gp.centre_of(*s), gp.centre_of(*g)
            _same_plan(gp.plan(start, goal), ref.plan(start, goal))
    assert found > 200


class _RecordingNav(NavController):
    """The nav controller, keeping the (static map, laser hits, start, goal) of every replan it makes."""

    def __init__(self, config: Config, into: list):
        super().__init__(config)
        self.into = into

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        super().start(scenario, pose)
        stack, replan = self.stack, self.stack.replan

        def recording(pose, map_points, now):
            self.into.append((stack.static_map, np.array(map_points, copy=True), tuple(pose[:2]), stack.goal))
            return replan(pose, map_points, now)

        stack.replan = recording


def record_replans(config: Config, families: list[str], scenarios: int, seconds: float) -> list[tuple]:
    """(static map, laser hits in the map frame, start, goal) of every replan nav makes while driving the
    first `scenarios` seeded cases of each family for up to `seconds` of simulated time each."""
    config.evaluation.time_limit_s = seconds
    asked: list[tuple] = []
    for case in seeded_protocol(config, families, scenarios):
        run_direct(_RecordingNav(config, asked), case.scenario, config, case.case_id)
    return asked


def test_compiled_search_plans_as_the_reference_on_nav_replans():
    # Every replan nav makes while driving seeded crowd and semantic cases: the marked map and the static
    # one, as NavStack.replan plans on them.
    config = Config()
    asked = record_replans(config, ["crowd", "semantic"], 2, 20.0)
    assert len(asked) > 20
    for static_map, map_points, start, goal in asked:
        ref_map = ReferencePlanner(static_map.distance, static_map.origin, static_map.resolution,
                                   static_map.robot_radius, static_map.inflation, static_map.inflation_cost)
        marked = static_map.with_points(map_points, config.nav.laser_obstacle_radius)
        ref_marked = ref_map.with_points(map_points, config.nav.laser_obstacle_radius)
        np.testing.assert_array_equal(marked.distance, ref_marked.distance)
        for grid, ref in ((marked, ref_marked), (static_map, ref_map)):
            _same_plan(grid.plan(start, goal), ref.plan(start, goal))


def test_layers_match_the_reference_without_inflation():
    distance = np.random.default_rng(2).uniform(0.0, 0.3, (30, 20))
    for inflation, cost in ((0.0, 5.0), (0.05, 0.0), (0.2, 7.5)):
        gp = GlobalPlanner(distance, (0.0, 0.0), 0.05, 0.11, inflation, cost)
        ref = ReferencePlanner(distance, (0.0, 0.0), 0.05, 0.11, inflation, cost)
        np.testing.assert_array_equal(gp.lethal, ref.lethal)
        np.testing.assert_array_equal(gp.cell_cost, ref.cell_cost)


def test_marking_matches_the_reference_on_random_points():
    # Points inside, on the edge of and outside the map, several in one cell, radius 0 and beyond a cell.
    rng = np.random.default_rng(5)
    gp = GlobalPlanner.from_geometry((-2, -1.5, 2.5, 2), [WALL], [[1.0, 1.0, 0.3]], 0.05, 0.11, 0.05)
    ref = ReferencePlanner(gp.distance, gp.origin, gp.resolution, gp.robot_radius, gp.inflation)
    for case in range(40):
        points = rng.uniform(-2.6, 3.1, (int(rng.integers(1, 200)), 2))
        points[: len(points) // 3] = np.round(points[: len(points) // 3], 1)  # shared cells
        radius = (0.0, 0.05, 0.2)[case % 3]
        np.testing.assert_array_equal(gp.with_points(points, radius).distance,
                                      ref.with_points(points, radius).distance)
