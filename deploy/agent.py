"""`python -m deploy.agent`: the trained policy (or the scripted controller) driving the robot
(the command lives in `deploy.control.agent`)."""

from deploy.control.agent import main

if __name__ == "__main__":
    raise SystemExit(main())
