"""Scenarios: complete, JSON-serialisable descriptions of one arena world, and the stages' randomization.

Coordinates: metres, the arena's centre at the origin, walls on the square's border at +-size/2;
angles in radians, counter-clockwise, 0 along +x. A `Scenario` holds everything a world needs, so a
world is a deterministic function of its scenario (and the robot's commands):

- `size`: side of the square arena;
- `world`: which static world (`worlds.py`): "arena" (the open square), "corridor", "rooms" or
  "map:<path of its YAML>", and its `walls`, line segments [x1, y1, x2, y2] inside the square that
  replace the square's border (empty for "arena"). The walls are the world: a scenario replays without
  its map file, and `world` only names where they came from;
- `obstacles`: static `Obstacle`s, convex polygons (vertex lists, counter-clockwise) or circles;
- `movers`: `MoverSpec`s (kind "obstacle" | "human" | "robot", radius, start position and heading,
  speed, and their own `seed`: a mover's randomness is drawn from its seed alone, never from the env;
  humans also have a motion `model`, a `behaviour`, a `group` and optional `waypoints`, `movers.py`);
- `robot_pose` (x, y, theta) and `goal` (x, y).

The evaluation builds scenarios with a fixed start and given goals and hands the same Scenario to every
planner; `generate_scenario` is a stage's per-episode randomization.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from common.arena.variety import episode_arena, most, varies_world
from common.arena.worlds import PLACEMENT_TRIES, world_layout
from common.config import BEHAVIOURS, HUMAN_MODELS, STAGES, WORLDS, Config

OBSTACLE_KINDS = ("polygon", "circle")
MOVER_KINDS = ("obstacle", "human", "robot")
MAX_WAYPOINTS = 8  # the longest route a human's spec may give (`movers.MoverState` keeps that many)


@dataclass
class Obstacle:
    """A static obstacle: `kind` "polygon" with `vertices` [[x, y], ...] (convex, CCW, 3-6 of them), or
    "circle" with `center` [x, y] and `radius`."""

    kind: str
    vertices: list[list[float]] = field(default_factory=list)
    center: list[float] = field(default_factory=lambda: [0.0, 0.0])
    radius: float = 0.0

    def bounding_circle(self) -> tuple[float, float, float]:
        """(cx, cy, r) of a circle that contains the obstacle (polygons: around the vertex mean)."""
        if self.kind == "circle":
            return self.center[0], self.center[1], self.radius
        return _bounding_circle(np.asarray(self.vertices, dtype=np.float64))

    def to_dict(self) -> dict:
        if self.kind == "circle":
            return {"kind": "circle", "center": list(self.center), "radius": self.radius}
        return {"kind": "polygon", "vertices": [list(p) for p in self.vertices]}

    @classmethod
    def from_dict(cls, data: dict) -> Obstacle:
        kind = data.get("kind")
        if kind == "circle":
            radius = float(data["radius"])
            if not radius > 0:
                raise ValueError(f"circle obstacle needs a radius > 0, got {radius}")
            return cls(kind="circle", center=[float(c) for c in data["center"]], radius=radius)
        if kind == "polygon":
            vertices = [[float(x), float(y)] for x, y in data["vertices"]]
            if len(vertices) < 3:
                raise ValueError(f"polygon obstacle needs >= 3 vertices, got {len(vertices)}")
            return cls(kind="polygon", vertices=vertices)
        raise ValueError(f"unknown obstacle kind {kind!r}; allowed: {', '.join(OBSTACLE_KINDS)}")


@dataclass
class MoverSpec:
    """A moving thing at its start: `kind` in MOVER_KINDS, `radius` [m], `position` [x, y], `heading` [rad],
    `speed` [m/s] (a social-force human's preferred speed) and `seed` (int) of its own randomness.
    Humans also have `model` (HUMAN_MODELS), `behaviour` (BEHAVIOURS, social-force humans), `group` (the
    social-force humans of one group share it, >= 0; -1 = alone) and `waypoints` [[x, y], ...] walked
    first (then random ones). JSON leaves out the defaults, so the paper's scenarios read as before."""

    kind: str
    radius: float
    position: list[float]
    heading: float
    speed: float
    seed: int
    model: str = "waypoint"
    behaviour: str = "regular"
    group: int = -1
    waypoints: list[list[float]] = field(default_factory=list)

    def to_dict(self) -> dict:
        data = {
            "kind": self.kind,
            "radius": self.radius,
            "position": list(self.position),
            "heading": self.heading,
            "speed": self.speed,
            "seed": self.seed,
        }
        if self.kind == "human":
            if self.model != "waypoint":
                data.update(model=self.model, behaviour=self.behaviour, group=self.group)
            if self.waypoints:
                data["waypoints"] = [list(p) for p in self.waypoints]
        return data

    @classmethod
    def from_dict(cls, data: dict) -> MoverSpec:
        kind = data.get("kind")
        if kind not in MOVER_KINDS:
            raise ValueError(f"unknown mover kind {kind!r}; allowed: {', '.join(MOVER_KINDS)}")
        model = data.get("model", "waypoint")
        if model not in HUMAN_MODELS:
            raise ValueError(f"unknown human model {model!r}; allowed: {', '.join(HUMAN_MODELS)}")
        behaviour = data.get("behaviour", "regular")
        if behaviour not in BEHAVIOURS:
            raise ValueError(f"unknown behaviour {behaviour!r}; allowed: {', '.join(BEHAVIOURS)}")
        waypoints = [[float(x), float(y)] for x, y in data.get("waypoints", [])]
        if len(waypoints) > MAX_WAYPOINTS:
            raise ValueError(f"a mover's route has at most {MAX_WAYPOINTS} waypoints, got {len(waypoints)}")
        return cls(
            kind=kind,
            radius=float(data["radius"]),
            position=[float(c) for c in data["position"]],
            heading=float(data.get("heading", 0.0)),
            speed=float(data["speed"]),
            seed=int(data["seed"]),
            model=model,
            behaviour=behaviour,
            group=int(data.get("group", -1)),
            waypoints=waypoints,
        )


@dataclass
class Scenario:
    """A complete world description (see the module docstring); `to_dict`/`from_dict` for JSON."""

    size: float
    obstacles: list[Obstacle]
    movers: list[MoverSpec]
    robot_pose: tuple[float, float, float]
    goal: tuple[float, float]
    world: str = "arena"
    walls: list[list[float]] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The JSON form; an "arena" scenario has no `world` and `walls` keys (its form predates them)."""
        data = {
            "size": self.size,
            "obstacles": [o.to_dict() for o in self.obstacles],
            "movers": [m.to_dict() for m in self.movers],
            "robot_pose": [float(v) for v in self.robot_pose],
            "goal": [float(v) for v in self.goal],
        }
        if self.world != "arena":
            data["world"] = self.world
            data["walls"] = [[float(v) for v in wall] for wall in self.walls]
        return data

    @classmethod
    def from_dict(cls, data: dict) -> Scenario:
        pose = [float(v) for v in data["robot_pose"]]
        goal = [float(v) for v in data["goal"]]
        if len(pose) != 3 or len(goal) != 2:
            raise ValueError(f"robot_pose needs (x, y, theta) and goal (x, y), got {pose} and {goal}")
        size = float(data["size"])
        if not size > 0:
            raise ValueError(f"arena size must be > 0, got {size}")
        world = data.get("world", "arena")
        walls = [[float(v) for v in wall] for wall in data.get("walls", [])]
        _check_walls(world, walls, size)
        return cls(
            size=size,
            obstacles=[Obstacle.from_dict(o) for o in data.get("obstacles", [])],
            movers=[MoverSpec.from_dict(m) for m in data.get("movers", [])],
            robot_pose=(pose[0], pose[1], pose[2]),
            goal=(goal[0], goal[1]),
            world=world,
            walls=walls,
        )


def _check_walls(world: object, walls: list[list[float]], size: float) -> None:
    """ValueError unless `world` names a world kind and `walls` are its finite segments inside the square."""
    labels = [w if w != "map" else "map:<path>" for w in WORLDS]
    if not (isinstance(world, str) and (world in labels or world.startswith("map:"))):
        raise ValueError(f"unknown world {world!r}; allowed: {', '.join(labels)}")
    if world == "arena" and walls:
        raise ValueError("an 'arena' scenario has the square's walls only: give no walls")
    if world != "arena" and not walls:
        raise ValueError(f"a {world!r} scenario needs its walls")
    half = size / 2 * (1 + 1e-9)
    for wall in walls:
        if len(wall) != 4 or not all(math.isfinite(v) and abs(v) <= half for v in wall):
            raise ValueError(f"a wall is [x1, y1, x2, y2] inside the +-{size / 2:g} m square, got {wall}")


@njit(cache=True)
def _bounding_circle(vertices):
    """`Obstacle.bounding_circle` of a polygon's (n, 2) vertices, compiled: numpy's `mean(axis=0)` (the rows
    summed in order, divided by n) and the largest `hypot` from it, bit for bit (the spawner asks for
    ~20 of them per episode)."""
    n = vertices.shape[0]
    cx = cy = 0.0
    for k in range(n):
        cx += vertices[k, 0]
        cy += vertices[k, 1]
    cx /= n
    cy /= n
    r = -np.inf
    for k in range(n):
        r = max(r, math.hypot(vertices[k, 0] - cx, vertices[k, 1] - cy))
    return cx, cy, r


def random_polygon(rng: np.random.Generator, center: tuple[float, float], size_min: float, size_max: float) -> list:
    """A convex polygon of 3-6 vertices on an ellipse of random radii in [size_min, size_max], randomly rotated.

    Points on an ellipse taken in angular order always form a convex polygon; the angles are evenly
    spaced with a jitter of at most 30 % of the spacing, so no two vertices nearly coincide.
    """
    n = int(rng.integers(3, 7))
    rx, ry = _uniform(rng, size_min, size_max, 2)
    rotation = _uniform(rng, -math.pi, math.pi)
    spacing = 2 * math.pi / n
    angles = [k * spacing + jitter * spacing for k, jitter in enumerate(_uniform(rng, -0.3, 0.3, n))]
    local = np.array([[rx * math.cos(a), ry * math.sin(a)] for a in angles])
    c, s = math.cos(rotation), math.sin(rotation)
    world = local @ np.array([[c, s], [-s, c]]) + np.asarray(center)
    return world.tolist()


def _uniform(rng: np.random.Generator, low: float, high: float, size: int | None = None) -> float | list[float]:
    """`rng.uniform(low, high, size)` as Python floats (one, or a list of `size`): numpy computes each as
    low + (high - low) * the generator's next double (`rng.random`), the same draws and the same
    arithmetic, at a third of the cost of numpy's call (the spawner makes dozens of them per episode)."""
    width = high - low
    if size is None:
        return low + width * rng.random()
    return [low + width * u for u in rng.random(size).tolist()]


def sample_goal(config: Config, rng: np.random.Generator, robot_xy: tuple[float, float], layout=None
                ) -> tuple[float, float]:
    """A goal at a distance in [goal_distance_min, goal_distance_max] from the robot, inside the walls with
    room for the robot around it. Falls back to any free point if the distance band has no room.
    `layout`: the episode's world (`worlds.world_layout`); None = the configured world, if it is fixed."""
    arena = config.arena
    if layout is None:
        if arena.world == "rooms":
            raise ValueError("sample_goal needs the episode's layout in a 'rooms' world (a new plan each episode)")
        layout = world_layout(config, rng)
    margin = arena.robot_radius + arena.goal_radius + arena.spawn_clearance / 2
    for _ in range(PLACEMENT_TRIES):
        distance = _uniform(rng, arena.goal_distance_min, arena.goal_distance_max)
        angle = _uniform(rng, -math.pi, math.pi)
        x = robot_xy[0] + distance * math.cos(angle)
        y = robot_xy[1] + distance * math.sin(angle)
        if layout.fits(x, y, margin):
            return float(x), float(y)
    return layout.draw(rng, margin)


def stage_movers(arena) -> int:
    """How many movers an episode of `arena.stage` spawns at most (for buffers sized to the stage), with
    `arena.variety_num_humans`' largest count of humans."""
    humans = arena.variety_num_humans
    if arena.stage == "dynamic":
        return arena.num_dynamic_obstacles
    if arena.stage == "semantic":
        return most(arena.num_humans, humans) + arena.num_robots
    if arena.stage == "crowd":
        return most(arena.crowd_num_humans, humans) + arena.crowd_num_robots
    return 0


def stage_static_obstacles(arena) -> int:
    """How many static obstacles an episode of `arena.stage` places at most (`arena.variety_num_static_obstacles`'
    largest count where it varies)."""
    base = arena.crowd_num_static_obstacles if arena.stage == "crowd" else arena.num_static_obstacles
    return most(base, arena.variety_num_static_obstacles)


def human_model(arena) -> str:
    """The humans' motion model on `arena.stage`: `arena.human_model`, or the stage's own for "stage"
    (crowd: social force; semantic: the paper's waypoint walkers)."""
    if arena.human_model != "stage":
        return arena.human_model
    return "social_force" if arena.stage == "crowd" else "waypoint"


def human_plan(arena, rng: np.random.Generator, count: int, groups: int, model: str | None = None) -> list[dict]:
    """The humans to place: model (`model`, default the stage's `human_model`), speed, behaviour and group
    of each. Social-force humans draw a preferred speed in [human_speed_min, human_speed_max] and a
    behaviour from `human_behaviours`; the first `groups` groups take 2-3 of them each (one speed and
    behaviour per group), the rest walk alone. Waypoint humans walk at `human_speed`."""
    if (model or human_model(arena)) == "waypoint":
        return [{"model": "waypoint", "speed": arena.human_speed} for _ in range(count)]
    shares = np.asarray(arena.human_behaviours, dtype=np.float64)
    # rng.choice(len(BEHAVIOURS), p=shares / shares.sum())'s own arithmetic and draw, without its checks per call
    cdf = (shares / shares.sum()).cumsum()
    cdf /= cdf[-1]
    plan: list[dict] = []
    group = 0
    while len(plan) < count:
        size = int(rng.integers(2, 4)) if group < groups else 1
        size = min(size, count - len(plan))
        speed = _uniform(rng, arena.human_speed_min, arena.human_speed_max)
        behaviour = BEHAVIOURS[int(cdf.searchsorted(rng.random(), side="right"))]
        tag = group if size > 1 else -1
        group += size > 1
        plan.extend({"model": "social_force", "speed": speed, "behaviour": behaviour, "group": tag}
                    for _ in range(size))
    return plan


def generate_scenario(
    config: Config, rng: np.random.Generator, robot_pose: tuple[float, float, float] | None = None
) -> Scenario:
    """One episode of the configured stage, drawn from `rng`.

    With `arena.variety_*` world ranges set, the episode's room size, obstacle and human counts and human
    speeds are drawn first (`variety.episode_arena`), and the episode is built from those.
    First the world (`worlds.world_layout`: `arena.world`, `arena.stage_size()` wide; a "rooms" plan is
    drawn here). The robot stands at `robot_pose`, or when None at the world's start (the arena's centre,
    elsewhere a random free place) with a random heading. Then the goal (`sample_goal`), then the static
    obstacles, then (dynamic: round obstacles; semantic and crowd: humans (`human_plan`) and robots) the
    movers; a group's members start within a metre of its first one. Every obstacle keeps
    `spawn_clearance` plus both radii away from the robot and the goal (tested on its bounding circle),
    lies inside the walls (`layout.obstacle_fits`), and movers also keep clear of the walls, the obstacles
    and each other. A thing that finds no room in `PLACEMENT_TRIES` draws is left out; in a walled world
    an obstacle gets `worlds.OBSTACLE_TRIES` draws, and the first that finds no room ends the obstacles
    (the world is full).
    """
    if varies_world(config.arena):  # this episode's room, counts and speeds (variety.py)
        config = dataclasses.replace(config, arena=episode_arena(config.arena, rng))
    arena = config.arena
    if arena.stage not in STAGES:
        raise ValueError(f"unknown stage {arena.stage!r}; allowed: {', '.join(STAGES)}")
    layout = world_layout(config, rng)
    if robot_pose is None:
        robot_pose = layout.start_pose(rng)
    robot_pose = (float(robot_pose[0]), float(robot_pose[1]), float(robot_pose[2]))
    goal = sample_goal(config, rng, robot_pose[:2], layout)
    keep_clear = [  # (x, y, radius + clearance) discs nothing may enter
        (robot_pose[0], robot_pose[1], arena.robot_radius + arena.spawn_clearance),
        (goal[0], goal[1], arena.goal_radius + arena.robot_radius + arena.spawn_clearance),
    ]

    def free(x: float, y: float, r: float, discs: list) -> bool:
        return all((x - cx) ** 2 + (y - cy) ** 2 > (r + cr) ** 2 for cx, cy, cr in discs)

    obstacles: list[Obstacle] = []
    placed: list[tuple[float, float, float]] = []  # their bounding circles
    for _ in range(stage_static_obstacles(arena)):
        for _ in range(layout.obstacle_tries):
            x, y = layout.draw(rng, layout.obstacle_margin)
            if not layout.may_hold_obstacle(x, y, placed):
                continue
            if rng.random() < arena.obstacle_circle_fraction:
                obstacle = Obstacle(
                    kind="circle",
                    center=[float(x), float(y)],
                    radius=_uniform(rng, arena.obstacle_size_min, arena.obstacle_size_max),
                )
            else:
                vertices = random_polygon(rng, (x, y), arena.obstacle_size_min, arena.obstacle_size_max)
                obstacle = Obstacle(kind="polygon", vertices=vertices)
            cx, cy, r = obstacle.bounding_circle()
            if free(cx, cy, r, keep_clear) and layout.obstacle_fits(cx, cy, r, placed):
                obstacles.append(obstacle)
                placed.append((cx, cy, r))
                break
        else:
            if layout.stop_when_full:  # a walled world is full: later obstacles would not fit either
                break

    mover_plan: list[tuple[str, float, dict]] = []  # (kind, radius, MoverSpec fields beyond the drawn ones)
    robots = 0
    if arena.stage == "dynamic":
        mover_plan += [("obstacle", arena.dynamic_obstacle_radius, {"speed": arena.dynamic_obstacle_speed})
                       ] * arena.num_dynamic_obstacles
    elif arena.stage == "semantic":
        mover_plan += [("human", arena.human_radius, h) for h in human_plan(arena, rng, arena.num_humans, 0)]
        robots = arena.num_robots
    elif arena.stage == "crowd":
        mover_plan += [("human", arena.human_radius, h)
                       for h in human_plan(arena, rng, arena.crowd_num_humans, arena.crowd_num_groups)]
        robots = arena.crowd_num_robots
    mover_plan += [("robot", arena.other_robot_radius, {"speed": arena.other_robot_speed})] * robots
    occupied = keep_clear + placed  # the obstacles' bounding circles
    safety = {
        "obstacle": arena.spawn_clearance,
        "human": arena.spawn_clearance + config.rewards.human_safety_distance,
        "robot": arena.spawn_clearance + config.rewards.robot_safety_distance,
    }
    movers: list[MoverSpec] = []
    leaders: dict[int, tuple[float, float]] = {}  # group -> its first member's start
    for kind, radius, fields in mover_plan:
        group = fields.get("group", -1)
        for _ in range(PLACEMENT_TRIES):
            if group in leaders:
                lx, ly = leaders[group]
                dx, dy = _uniform(rng, -1.0, 1.0, 2)
                x, y = dx + lx, dy + ly
                if not layout.fits(x, y, radius + 0.01):
                    continue
            else:
                x, y = layout.draw(rng, radius, 0.01)
            # Movers start a further safety distance away from the robot: no episode starts in a violation.
            if free(x, y, radius + 0.01, occupied) and free(x, y, radius + safety[kind], keep_clear[:1]):
                movers.append(MoverSpec(kind=kind, radius=radius, position=[float(x), float(y)],
                                        heading=_uniform(rng, -math.pi, math.pi),
                                        seed=int(rng.integers(0, 2**63 - 1)), **fields))
                occupied.append((float(x), float(y), radius))
                if group >= 0:
                    leaders.setdefault(group, (float(x), float(y)))
                break
    walls = [] if layout.name == "arena" else layout.walls.tolist()
    return Scenario(size=layout.size, obstacles=obstacles, movers=movers, robot_pose=robot_pose, goal=goal,
                    world=layout.name, walls=walls)
