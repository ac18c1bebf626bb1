"""Per-actor dedup of chunks: which (actor, seq) pairs the replay buffer already stores.

Each actor sends seqs 0, 1, 2, ... and may resend. Per actor the buffer keeps `contiguous` (every
seq below it is stored) and a 512-bit window of stored seqs above it, in two alternating slots of
the actors table (`actors.bin`), each stamped with the generation of the commit that wrote it (a
slot newer than the committed header is ignored on reopen). A seq more than 512 ahead slides the
window (the gap is treated as lost for good and counted in `window_slides`): actors hold at most
`max_unacked_chunks` in flight.
"""

from __future__ import annotations

import numpy as np

DEDUP_WINDOW = 512  # seqs above `contiguous` remembered per actor
ACTOR_NAME_BYTES = 64
_WINDOW_WORDS = DEDUP_WINDOW // 64
_DEDUP_SLOT = np.dtype([("gen", "<i8"), ("contiguous", "<i8"), ("bits", "<u8", (_WINDOW_WORDS,))])
ACTOR_DTYPE = np.dtype([("name", f"S{ACTOR_NAME_BYTES}"), ("slots", _DEDUP_SLOT, (2,))])  # one row per actor


class ActorDedup:
    """In-memory dedup state of one actor: every seq < contiguous is stored, plus `above`."""

    __slots__ = ("index", "contiguous", "above")

    def __init__(self, index: int, contiguous: int = 0, above: set[int] | None = None):
        self.index = index
        self.contiguous = contiguous
        self.above = above if above is not None else set()

    def contains(self, seq: int) -> bool:
        return seq < self.contiguous or seq in self.above

    def add(self, seq: int) -> bool:
        """Record `seq`; returns True when the window had to slide (a gap given up)."""
        self.above.add(seq)
        while self.contiguous in self.above:
            self.above.discard(self.contiguous)
            self.contiguous += 1
        slid = False
        if self.above and max(self.above) - self.contiguous >= DEDUP_WINDOW:
            self.contiguous = max(self.above) - DEDUP_WINDOW + 1
            self.above = {s for s in self.above if s >= self.contiguous}
            while self.contiguous in self.above:
                self.above.discard(self.contiguous)
                self.contiguous += 1
            slid = True
        return slid

    def bits(self) -> np.ndarray:
        words = np.zeros(_WINDOW_WORDS, dtype=np.uint64)
        for s in self.above:
            offset = s - self.contiguous
            words[offset // 64] |= np.uint64(1) << np.uint64(offset % 64)
        return words

    @classmethod
    def from_bits(cls, index: int, contiguous: int, words: np.ndarray) -> ActorDedup:
        above = set()
        for w in range(_WINDOW_WORDS):
            word = int(words[w])
            while word:
                low = word & -word
                above.add(contiguous + w * 64 + low.bit_length() - 1)
                word ^= low
        return cls(index, contiguous, above)


class DedupTable:
    """Every actor's `ActorDedup`, persisted in the actors table `rows` (a memory map of ACTOR_DTYPE)."""

    def __init__(self, rows: np.ndarray, num_actors: int, committed_gen: int):
        self._rows = rows
        self._by_name: dict[str, ActorDedup] = {}
        for i in range(num_actors):
            row = rows[i]
            slots = row["slots"]
            for s in range(2):  # writes newer than the committed header never happened
                if slots[s]["gen"] > committed_gen:
                    slots[s]["gen"] = -1
            best = 0 if slots[0]["gen"] >= slots[1]["gen"] else 1
            name = bytes(row["name"]).decode(errors="replace")
            if slots[best]["gen"] < 0:
                self._by_name[name] = ActorDedup(i)
            else:
                self._by_name[name] = ActorDedup.from_bits(i, int(slots[best]["contiguous"]), slots[best]["bits"])

    def get(self, name: str) -> ActorDedup | None:
        return self._by_name.get(name)

    def register(self, name: str, index: int) -> ActorDedup:
        """A new actor in row `index`; it counts once the header commits num_actors = index + 1."""
        row = self._rows[index]
        row["name"] = name.encode()
        row["slots"]["gen"] = -1
        dedup = self._by_name[name] = ActorDedup(index)
        return dedup

    def record(self, dedup: ActorDedup, seq: int, gen: int) -> bool:
        """Add `seq` and write the actor's slot stamped `gen` (the commit to come); True if the window slid."""
        slid = dedup.add(seq)
        slots = self._rows[dedup.index]["slots"]
        target = 0 if slots[0]["gen"] <= slots[1]["gen"] else 1
        slots[target] = (gen, dedup.contiguous, dedup.bits())
        return slid

    def names(self) -> dict[int, str]:
        """Actor row index -> actor name."""
        return {d.index: name for name, d in self._by_name.items()}
