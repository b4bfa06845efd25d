"""Per-facet coverage as a bitset: bit i (least significant bit first) of byte i // 8 is facet i.

35k facets take 4.4 kB, against about 200 kB as a JSON list of booleans.
"""

from __future__ import annotations

import numpy as np


def pack_facets(covered) -> bytes:
    return np.packbits(np.asarray(covered, dtype=bool), bitorder="little").tobytes()


def unpack_facets(bits: bytes, facets: int) -> np.ndarray:
    return np.unpackbits(np.frombuffer(bits, dtype=np.uint8), count=facets, bitorder="little").astype(bool)
