"""Weights broadcast: versioned network weights from the learner to every actor.

`publish()` encodes a `Weights` message (version, epsilon, env steps, layout name, hidden widths,
parameter arrays) and puts it on `weights` with congestion control BLOCK (a weights message must not
be dropped). The same encoded bytes are kept as "latest" and served on `weights/latest` to late
joiners (a restarted actor asks once at start-up), by a `LatestPublisher` (learner/latest.py).

The first `publish()` also declares the learner's liveliness token `alive/learner/0/<zid>`: the actors
take a new token as a new learner incarnation, whose versions may start anywhere (a resumed run
restarts from its checkpoint's version); within one incarnation they only believe versions that
advance as fast as a learner can publish (actors/weights.py). Declared at the first weights, not
before: a resumed learner first stops the processes left over from the earlier run by their tokens.
"""

from __future__ import annotations

from common import wire
from common.network import state_to_arrays
from common.transport import undeclare
from learner.latest import LatestPublisher


class WeightsBroadcaster:
    """Publishes weights and answers `weights/latest` (learner/latest.py). `close()` undeclares both."""

    def __init__(self, session, keys, run: str, layout: str, hidden: list[int]) -> None:
        self.session = session
        self.keys = keys
        self._token = None
        self.run = run
        self.layout = layout
        self.hidden = list(hidden)
        self.version = 0
        self._latest = LatestPublisher(session, keys.weights, keys.weights_latest)

    @property
    def published(self) -> int:
        return self._latest.published

    @property
    def served(self) -> int:
        return self._latest.served

    def publish(self, net, version: int, epsilon: float, env_steps: int) -> int:
        """Encode and publish the network's weights as `version`; returns the payload size in bytes."""
        message = wire.Weights(
            version=int(version),
            epsilon=float(epsilon),
            env_steps=int(env_steps),
            layout=self.layout,
            hidden=self.hidden,
            state=state_to_arrays(net),
        )
        payload = wire.encode(message, self.run)
        self.version = int(version)
        if self._token is None:  # the learner's token names its incarnation: weights versions start anew with it
            token_key = self.keys.alive("learner", "0", str(self.session.zid()))
            self._token = self.session.liveliness().declare_token(token_key)
        self._latest.publish(payload)
        return len(payload)

    def close(self) -> None:
        self._latest.close()
        undeclare(self._token)
