"""flightcore.mavlink.statustext: chunks within 50 bytes, whole code points, terminator rule."""

from __future__ import annotations

import pytest

from flightcore.mavlink.statustext import next_chunk_id, statustext_chunks


def test_short_text_is_one_message_without_id():
    assert statustext_chunks("hello", 7) == [(b"hello", 0, 0)]
    assert statustext_chunks("x" * 50, 7) == [(b"x" * 50, 0, 0)]


def test_long_text_chunks_rejoin_and_full_last_chunk_gets_a_terminator():
    out = statustext_chunks("a" * 100, 3)
    assert out == [(b"a" * 50, 3, 0), (b"a" * 50, 3, 1), (b"", 3, 2)]
    out = statustext_chunks("b" * 120, 9)
    assert [len(c) for c, _, _ in out] == [50, 50, 20] and {i for _, i, _ in out} == {9}


@pytest.mark.parametrize("text", ["é" * 40, "x" + "€" * 30, "🙂" * 20 + "tail", "a" * 49 + "ü" * 10])
def test_no_code_point_is_split(text):
    out = statustext_chunks(text, 1)
    assert all(len(c) <= 50 for c, _, _ in out)
    assert "".join(c.decode("utf-8") for c, _, _ in out) == text   # each chunk decodes alone
    assert [s for _, _, s in out] == list(range(len(out)))


def test_at_most_256_chunks_and_ids_wrap_without_zero():
    assert len(statustext_chunks("z" * 50 * 300, 1)) == 256
    assert next_chunk_id(65535) == 1 and next_chunk_id(0) == 1 and next_chunk_id(5) == 6
    with pytest.raises(ValueError):
        statustext_chunks("q" * 60, 0)
