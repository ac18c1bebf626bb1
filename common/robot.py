"""The Turtlebot3 Burger's velocity limits, named once for the simulator, the bridge and the config.

Every velocity command is clamped to these before it drives a robot (the simulated world's `advance`,
the bridge's drive limits).
"""

MAX_LINEAR_VELOCITY = 0.22  # [m/s] Turtlebot3 Burger
MAX_ANGULAR_VELOCITY = 2.84  # [rad/s] Turtlebot3 Burger
