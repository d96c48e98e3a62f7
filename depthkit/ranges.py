"""``START:STOP`` ranges of frames or episodes, as every command's ``--frames`` spells them.

One parser for all of them, so that ``ingest nyu --frames``, ``view --frames`` and ``view
--episodes`` agree: indices count from 0, either end may be left out, and a negative or
reversed range is an error rather than an empty selection that does nothing quietly.
"""

from __future__ import annotations

from depthkit.errors import InputError

__all__ = ["parse_range"]


def parse_range(spec: str | None, what: str = "--frames") -> tuple[int, int | None]:
    """``"a:b"`` (``a`` defaults to 0, ``b`` to the end: None) or ``"i"`` (just ``i``) as a
    half-open ``(start, stop)``; an `InputError` naming `what` for anything else.

    The caller holds `stop` to the length of what it selects from (clipping it or refusing).
    """
    text = "" if spec is None else spec.strip()
    if text in ("", ":"):
        return 0, None
    parts = text.split(":")
    if len(parts) > 2:
        raise InputError(f"{what} must be START:STOP or one index (e.g. 0:100 or 5), got {spec!r}")
    try:
        numbers = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise InputError(f"{what} must be START:STOP or one index (e.g. 0:100 or 5), got {spec!r}") from None
    if any(n is not None and n < 0 for n in numbers):
        raise InputError(f"{what} {spec!r}: indices count from 0 and cannot be negative")
    if len(numbers) == 1:
        index = numbers[0]
        assert index is not None  # an empty spec returned above
        return index, index + 1
    start = numbers[0] or 0
    stop = numbers[1]
    if stop is not None and stop <= start:
        raise InputError(f"{what} {spec!r} is empty or reversed: STOP must be greater than START")
    return start, stop
