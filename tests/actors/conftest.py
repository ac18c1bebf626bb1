"""The zenoh hub the actor tests connect to: (endpoint, session) of a session listening on loopback."""

from __future__ import annotations

import pytest

from common.config import ZenohConfig
from common.transport import close_session, free_loopback_endpoint, open_session


@pytest.fixture
def hub():
    endpoint = free_loopback_endpoint()
    session = open_session(ZenohConfig(), listen=[endpoint])
    try:
        yield endpoint, session
    finally:
        close_session(session)
