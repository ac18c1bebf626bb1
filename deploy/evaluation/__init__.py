"""The evaluation: the scenario protocols, the per-run and aggregate metrics, and the
`python -m deploy.evaluate` command that runs every planner on the same scenarios."""
