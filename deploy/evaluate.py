"""`python -m deploy.evaluate`: the comparison table of planners and models (the command lives in
`deploy.evaluation.evaluate`). Ctrl-C or SIGTERM stops the bridge and planner children and exits 130."""

import sys

from deploy.evaluation.evaluate import main

if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:
        print("evaluation interrupted; bridge and planners stopped, no results written", file=sys.stderr)
        raise SystemExit(130) from None
