"""The hardware-less Turtlebot3 bridge (`python -m deploy.bridge`); see docs/deploy.md.

`Bridge` (deploy.bridge.sim) is the simulated robot and its sensors over zenoh; `RosWire`
(deploy.bridge.wire) is the one place every published and accepted sample passes (recording taps).
"""

from deploy.bridge.latency import CONTROL_ATTACHMENT
from deploy.bridge.sim import Bridge
from deploy.bridge.wire import RosWire, WireSample

__all__ = ["Bridge", "CONTROL_ATTACHMENT", "RosWire", "WireSample"]
