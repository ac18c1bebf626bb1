"""Dedup of chunks per actor incarnation: which (actor, incarnation, seq) the replay buffer stores.

An incarnation is one actor session (its zenoh id); its liveliness token
`alive/actor/<actor>/<zid>` announces it. Only an announced incarnation's chunks are taken, so the
table holds only incarnations that exist(ed): a stranger's chunks under made-up ids never enter it.

Per incarnation the table keeps a window of sequence numbers, not a high-water mark: `top`, the
highest seq stored, and one bit for each of the DEDUP_WINDOW seqs up to it (stored or not). A seq

* inside the window is a duplicate when its bit is set, else it is stored (a late or resent chunk);
* above it by at most `max_ahead` (the actor's `max_unacked_chunks`) is stored and moves the window;
* further ahead, or below the window, is implausible and refused ("seq"): an actor's seqs in flight
  lie within `max_unacked_chunks` of its highest stored one, so only a forger sends such a seq, and
  refusing it (instead of sliding the window) keeps every later real chunk storable.

Persistence: one row of the actors table (`actors.bin`) per incarnation, with two alternating slots
stamped with the generation of the commit that wrote them (a slot newer than the committed header is
ignored on reopen). The rows in use are 0..num_actors-1 (the header commits num_actors). When the
token of an incarnation vanishes it is retired: it takes no more chunks, but its row is kept (a
session that reconnects keeps its state) until a new incarnation needs a row and none is free; then
the row retired longest ago whose chunks have all left the buffer is reused.
"""

from __future__ import annotations

import numpy as np

DEDUP_WINDOW = 512  # seqs remembered below and including an incarnation's highest stored seq
ACTOR_NAME_BYTES = 64
INCARNATION_BYTES = 32
_WINDOW_WORDS = DEDUP_WINDOW // 64
_WINDOW_MASK = (1 << DEDUP_WINDOW) - 1
_DEDUP_SLOT = np.dtype([("gen", "<i8"), ("top", "<i8"), ("bits", "<u8", (_WINDOW_WORDS,))])
ACTOR_DTYPE = np.dtype([("name", f"S{ACTOR_NAME_BYTES}"), ("incarnation", f"S{INCARNATION_BYTES}"),
                        ("slots", _DEDUP_SLOT, (2,))])  # one row per incarnation

Identity = tuple[str, str]  # (actor id, incarnation)


class IncarnationDedup:
    """In-memory state of one incarnation: `top` (-1: nothing stored yet) and the window bits
    (bit i: seq top - i is stored), its row `index` and the buffer position of its latest chunk."""

    __slots__ = ("index", "top", "window", "last_chunk")

    def __init__(self, index: int, top: int = -1, window: int = 0, last_chunk: int = -1):
        self.index = index
        self.top = top
        self.window = window
        self.last_chunk = last_chunk

    def verdict(self, seq: int, max_ahead: int) -> str:
        """"new", "duplicate", "ahead" (beyond top + max_ahead) or "behind" (below the window)."""
        if seq > self.top + max_ahead:
            return "ahead"
        if seq > self.top:
            return "new"
        offset = self.top - seq
        if offset >= DEDUP_WINDOW:
            return "behind"
        return "duplicate" if (self.window >> offset) & 1 else "new"

    def add(self, seq: int) -> None:
        """Mark `seq` stored (it passed `verdict` as "new")."""
        if seq > self.top:
            self.window = ((self.window << (seq - self.top)) | 1) & _WINDOW_MASK
            self.top = seq
        else:
            self.window |= 1 << (self.top - seq)

    def words(self) -> np.ndarray:
        return np.frombuffer(self.window.to_bytes(DEDUP_WINDOW // 8, "little"), dtype="<u8")

    @classmethod
    def from_slot(cls, index: int, top: int, words: np.ndarray) -> IncarnationDedup:
        window = int.from_bytes(np.ascontiguousarray(words, dtype="<u8").tobytes(), "little")
        return cls(index, top, window)


class DedupTable:
    """Every incarnation's `IncarnationDedup`, persisted in the actors table `rows` (a memory map of
    ACTOR_DTYPE), and the set of announced (live) incarnations, which is not persisted: the tokens
    are announced again to a restarted service.

    `chunk_rows` are the actor rows of the live chunks, oldest first, starting at buffer position
    `first_chunk` (to know which retired rows still have chunks in the buffer).
    """

    def __init__(self, rows: np.ndarray, num_rows: int, committed_gen: int, chunk_rows: np.ndarray,
                 first_chunk: int):
        self._rows = rows
        self.max_rows = len(rows)
        self._by_id: dict[Identity, IncarnationDedup] = {}
        self._ids: dict[int, Identity] = {}  # row index -> identity
        self._live: set[Identity] = set()
        self._retired: dict[int, None] = {}  # row indices of unannounced incarnations, longest retired first
        for i in range(num_rows):
            self._load_row(i, committed_gen)
        for offset, index in enumerate(chunk_rows):
            if 0 <= index < num_rows:
                self._by_id[self._ids[int(index)]].last_chunk = first_chunk + offset

    def _load_row(self, i: int, committed_gen: int) -> None:
        row = self._rows[i]
        slots = row["slots"]
        for s in range(2):  # writes newer than the committed header never happened
            if slots[s]["gen"] > committed_gen:
                slots[s]["gen"] = -1
        best = 0 if slots[0]["gen"] >= slots[1]["gen"] else 1
        identity = (bytes(row["name"]).decode(errors="replace"), bytes(row["incarnation"]).decode(errors="replace"))
        if slots[best]["gen"] < 0:
            dedup = IncarnationDedup(i)
        else:
            dedup = IncarnationDedup.from_slot(i, int(slots[best]["top"]), slots[best]["bits"])
        self._by_id[identity] = dedup
        self._ids[i] = identity
        self._retired[i] = None  # until its token is seen again

    # ---- announcements ---------------------------------------------------------------------
    def announce(self, identity: Identity) -> bool:
        """A token appeared; False (ignored) if `max_rows` incarnations are already announced."""
        if identity not in self._live and len(self._live) >= self.max_rows:
            return False
        self._live.add(identity)
        dedup = self._by_id.get(identity)
        if dedup is not None:
            self._retired.pop(dedup.index, None)
        return True

    def retire(self, identity: Identity) -> None:
        """A token vanished: the incarnation takes no more chunks; its row may be reused."""
        self._live.discard(identity)
        dedup = self._by_id.get(identity)
        if dedup is not None:
            self._retired[dedup.index] = None

    def is_live(self, identity: Identity) -> bool:
        return identity in self._live

    @property
    def live_count(self) -> int:
        return len(self._live)

    # ---- rows ------------------------------------------------------------------------------
    def get(self, identity: Identity) -> IncarnationDedup | None:
        return self._by_id.get(identity)

    def register(self, identity: Identity, num_rows: int, first_chunk: int) -> IncarnationDedup | None:
        """A row for a new incarnation: row `num_rows` if the table has room (the caller commits
        num_rows + 1 with its first chunk), else a reused retired row without chunks at or after
        buffer position `first_chunk`; None when there is neither."""
        if num_rows < self.max_rows:
            index = num_rows
        else:
            index = next((i for i in self._retired if self._by_id[self._ids[i]].last_chunk < first_chunk), None)
            if index is None:
                return None
            del self._retired[index]
            del self._by_id[self._ids[index]]
        row = self._rows[index]
        row["name"] = identity[0].encode()
        row["incarnation"] = identity[1].encode()
        row["slots"]["gen"] = -1
        dedup = self._by_id[identity] = IncarnationDedup(index)
        self._ids[index] = identity
        return dedup

    def record(self, dedup: IncarnationDedup, seq: int, gen: int, position: int) -> None:
        """Add `seq` (stored at buffer position `position`) and write the row's older slot stamped
        `gen`, the commit to come."""
        dedup.add(seq)
        dedup.last_chunk = position
        slots = self._rows[dedup.index]["slots"]
        target = 0 if slots[0]["gen"] <= slots[1]["gen"] else 1
        slots[target] = (gen, dedup.top, dedup.words())

    def identities(self) -> dict[int, Identity]:
        """Row index -> (actor id, incarnation)."""
        return dict(self._ids)
