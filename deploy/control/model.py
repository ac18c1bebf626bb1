"""A trained DQN model as a controller (`deploy.control.controller`), greedy: the evaluation's direct
mode drives with it in-process; through the bridge the model runs in `deploy.agent`."""

from __future__ import annotations

import math

from common.arena.actions import ACTIONS
from common.arena.scenario import Scenario
from common.config import Config
from deploy.control.controller import Command, Sensed
from deploy.control.packer import ObservationPacker


class ModelController:
    """A trained DQN model, greedy (for the direct mode; through the bridge it is `deploy.agent`)."""

    def __init__(self, config: Config, path: str):
        from common.policy import Policy  # torch only where a model is evaluated

        self.config = config
        self.policy = Policy.from_model_file(path)
        self.layout = self.policy.layout
        self.packer = ObservationPacker.for_arena(self.layout, config.arena)
        self.name = path

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        del scenario, pose

    def act(self, s: Sensed) -> Command:
        x, y, th = s.pose
        dx, dy = s.goal[0] - x, s.goal[1] - y
        angle = math.atan2(dy, dx) - th
        angle = math.atan2(math.sin(angle), math.cos(angle))
        obs = self.packer.pack(s.ranges, math.hypot(dx, dy), angle, human=s.human, robot=s.robot)
        action = int(self.policy.greedy(obs[None])[0])
        return Command(ACTIONS[action].v, ACTIONS[action].w, "ok")
