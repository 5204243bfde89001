"""What a formula needs and names, computed without recursion: its nesting depth, the regions
it reads, the largest state component it reads."""

from __future__ import annotations

from stl.syntax import MAX_DEPTH, Compare, Formula, InBox, InCircle, InRegion


def depth(phi: Formula) -> int:
    """Nesting depth (an atom has depth 1), computed without recursion."""
    best = 0
    stack = [(phi, 1)]
    while stack:
        node, d = stack.pop()
        best = max(best, d)
        stack.extend((c, d + 1) for c in node.children)
    return best


def check_depth(phi: Formula) -> None:
    d = depth(phi)
    if d > MAX_DEPTH:
        raise ValueError(f"formula nests {d} levels deep; at most {MAX_DEPTH} are supported")


def region_names(phi: Formula) -> list[str]:
    """Region names in order of first appearance."""
    seen: dict[str, None] = {}
    for node in phi.walk():
        if isinstance(node, InRegion):
            seen.setdefault(node.name, None)
    return list(seen)


def max_state_index(phi: Formula) -> int:
    """Largest state component the formula reads (positions are 0 and 1); -1 if none."""
    best = -1
    for node in phi.walk():
        if isinstance(node, (InRegion, InBox, InCircle)):
            best = max(best, 1)
        elif isinstance(node, Compare):
            best = max(best, node.index)
    return best
