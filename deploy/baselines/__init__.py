"""The classic baselines the agent is compared with: DWA, the A* global planner on the static map,
and the navigation stack that combines them."""
