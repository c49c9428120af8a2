"""The static cut of the hybrid map: uniform ``x_left`` segments, logarithmic ``d'`` regions."""

from __future__ import annotations

__all__ = ["log_edges", "uniform_edges"]


def uniform_edges(width: int, segments: int) -> list[int]:
    """``segments + 1`` integer edges cutting ``[0, width)`` into near-equal segments.

    Examples:
        >>> uniform_edges(320, 10)[:4]
        [0, 32, 64, 96]
        >>> uniform_edges(320, 3)
        [0, 107, 213, 320]
    """
    if isinstance(segments, bool) or not isinstance(segments, int) or not 1 <= segments <= width:
        raise ValueError(f"n_x must be an int in [1, {width}] (segments of >= 1 px), got {segments!r}")
    return [round(i * width / segments) for i in range(segments + 1)]


def log_edges(regions: int, low: int = 1, high: int = 32) -> list[int]:
    """The ``regions - 1`` inner edges of a logarithmic cut of ``d'``.

    Geometric between ``low`` and ``high``, rounded to integers.

    Examples:
        >>> log_edges(7)
        [1, 2, 4, 8, 16, 32]
        >>> log_edges(5, 1, 27)
        [1, 3, 9, 27]
    """
    if isinstance(regions, bool) or not isinstance(regions, int) or regions < 1:
        raise ValueError(f"n_d must be an int >= 1, got {regions!r}")
    if regions == 1:
        return []
    if regions == 2:
        return [low]
    if not 0 < low < high:
        raise ValueError(f"log edges need 0 < low < high, got low={low!r}, high={high!r}")
    edges = [round(low * (high / low) ** (i / (regions - 2))) for i in range(regions - 1)]
    if len(set(edges)) != len(edges):
        raise ValueError(
            f"n_d={regions}: {regions} logarithmic d' regions between {low} and {high} would repeat an "
            f"integer edge ({edges}); widen [low, high] or use fewer regions"
        )
    return edges
