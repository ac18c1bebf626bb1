"""A trained DQN model as a controller (`deploy.control.controller`), greedy: the evaluation's direct
mode drives with it in-process; through the bridge the model runs in `deploy.agent`."""

from __future__ import annotations

import numpy as np

from common.arena.actions import ACTIONS
from common.arena.scenario import Scenario
from common.config import Config
from common.geometry import range_and_bearing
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
        distance, angle = range_and_bearing(np.array([s.pose], dtype=np.float64), np.array([s.goal], dtype=np.float64))
        obs = self.packer.pack(s.ranges, float(distance[0]), float(angle[0]), human=s.human, robot=s.robot)
        action = int(self.policy.greedy(obs[None])[0])
        return Command(ACTIONS[action].v, ACTIONS[action].w, "ok")
