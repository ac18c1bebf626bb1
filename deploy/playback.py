"""`python -m deploy.playback`: replay an MCAP recording into the Rerun view
(the command lives in `deploy.ros.playback`)."""

from deploy.ros.playback import main

if __name__ == "__main__":
    raise SystemExit(main())
