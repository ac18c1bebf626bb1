"""The zenoh hub the actor tests connect to: the run's router (`tests.run_network.RunHub`) on loopback,
for the run id of the test module (`RUN`)."""

from __future__ import annotations

import pytest

from tests.run_network import run_hub


@pytest.fixture
def hub(tmp_path, request):
    with run_hub(tmp_path, request.module.RUN) as network:
        yield network
