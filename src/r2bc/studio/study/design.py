"""Who does what in which order: anonymous participant ids and counterbalanced orders of the conditions."""

from __future__ import annotations


def participant_id(index: int) -> str:
    """P01, P02, ... (index from 0): ids that name no one."""
    return f"P{index + 1:02d}"


def balanced_latin_square(n: int) -> list[list[int]]:
    """The orders of n conditions (Williams' design): every condition comes once in each position, and for even
    n each condition follows every other exactly once. For odd n the square and its mirror (2n orders) balance
    the carry-over."""
    if n < 1:
        raise ValueError("a Latin square needs at least one condition")
    first, low, high = [0], 1, n - 1
    while len(first) < n:  # 0, 1, n-1, 2, n-2, ...
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    return rows if n % 2 == 0 else rows + [row[::-1] for row in rows]


def order_of(index: int, n_conditions: int, design: str = "balanced-latin-square") -> list[int]:
    """Participant ``index``'s order of the conditions: the design's orders dealt out in turn."""
    if design == "as-listed":
        return list(range(n_conditions))
    orders = balanced_latin_square(n_conditions)
    return orders[index % len(orders)]
