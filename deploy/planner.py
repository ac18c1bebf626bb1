"""`python -m deploy.planner`: a classic planner (dwa or nav) driving the robot
(the command lives in `deploy.control.planner`)."""

from deploy.control.planner import main

if __name__ == "__main__":
    raise SystemExit(main())
