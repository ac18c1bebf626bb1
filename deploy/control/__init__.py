"""Control: the clock-paced node that runs a controller on the robot's topics, the trained agent, the
classic planners' process, and the observation packer every consumer of sensor messages uses."""
