"""A training run's network for tests: the learner's side (credentials, the router) and what a client needs.

    with run_hub(tmp_path, "myrun") as hub:          # hub.session: the router's own session (not filtered)
        open_run_session(hub.zenoh, "actor")         # a client of the run, logged in as an actor
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import zenoh

from common.config import ZenohConfig
from common.transport import close_session, free_loopback_endpoint, open_run_session
from common.trust import make_credentials


class RunHub(NamedTuple):
    """The learner's end of a run's network."""

    endpoint: str  # where the router listens
    session: zenoh.Session  # the router's session: its own traffic is local, never filtered
    zenoh: ZenohConfig  # a client's settings: namespace, run id, connect, credentials

    @property
    def credentials(self) -> str:
        return self.zenoh.credentials


@contextlib.contextmanager
def run_hub(directory: Path, run_id: str, namespace: str = "arenaz") -> Iterator[RunHub]:
    """Credentials in `directory` and the run's router on a free loopback port; closed on exit."""
    creds = make_credentials(Path(directory) / "credentials.json")
    endpoint = free_loopback_endpoint()
    zcfg = ZenohConfig(namespace=namespace, run_id=run_id, connect=[endpoint], credentials=str(creds.path))
    session = open_run_session(zcfg, "learner", listen=[endpoint], connect=[])
    try:
        yield RunHub(endpoint, session, zcfg)
    finally:
        close_session(session)
