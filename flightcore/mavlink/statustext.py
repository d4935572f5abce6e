"""STATUSTEXT chunking: one text -> the (text bytes, id, chunk_seq) of each message to send.

The ``text`` field is 50 bytes of UTF-8, NUL-padded. A longer text goes out in MAVLink 2 chunks
(the ``id`` / ``chunk_seq`` extension fields, common.xml): every chunk carries the same non-zero
id and its index; a chunk shorter than 50 bytes ends the text, so a text whose last chunk is
full gets an empty terminator chunk. Chunks never split a UTF-8 code point (a receiver decoding
each chunk alone shows no replacement character). At most 256 chunks (chunk_seq is uint8).
"""

from __future__ import annotations

TEXT_LEN = 50
MAX_CHUNKS = 256


def _cut(data: bytes, start: int, limit: int) -> int:
    """End (exclusive) of the chunk starting at ``start``: at most ``limit`` bytes, moved back
    off UTF-8 continuation bytes so no code point is split."""
    end = min(start + limit, len(data))
    if end == len(data):
        return end
    back = end
    while back > start and data[back] & 0xC0 == 0x80:
        back -= 1
    return back if back > start else end


def statustext_chunks(text: str, chunk_id: int) -> list[tuple[bytes, int, int]]:
    """The STATUSTEXT messages of ``text`` as (text bytes, id, chunk_seq).

    A text of at most 50 UTF-8 bytes is one message with id 0. A longer one is split at code-point
    boundaries into chunks of at most 50 bytes, all with ``chunk_id`` (1..65535, the caller's
    counter), chunk_seq 0, 1, ...; an empty chunk follows a full last chunk.
    """
    data = text.encode("utf-8", errors="replace")
    if len(data) <= TEXT_LEN:
        return [(data, 0, 0)]
    if not 1 <= chunk_id <= 0xFFFF:
        raise ValueError(f"STATUSTEXT chunk id {chunk_id} outside 1..65535")
    chunks: list[bytes] = []
    pos = 0
    while pos < len(data) and len(chunks) < MAX_CHUNKS:
        end = _cut(data, pos, TEXT_LEN)
        chunks.append(data[pos:end])
        pos = end
    if len(chunks[-1]) == TEXT_LEN and len(chunks) < MAX_CHUNKS:
        chunks.append(b"")
    return [(c, chunk_id, i) for i, c in enumerate(chunks)]


def next_chunk_id(previous: int) -> int:
    """The chunk id after ``previous`` (1..65535, wrapping, never 0)."""
    return previous % 0xFFFF + 1
