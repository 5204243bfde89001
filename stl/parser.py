"""Parser for the formula syntax of README, Formulas (hand-written recursive descent).

Prefix operators are collected in a loop and bracket nesting is capped at
``MAX_DEPTH``, so arbitrarily deep input gives a ParseError, never a RecursionError.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from stl.measures import depth
from stl.syntax import (
    MAX_DEPTH, Always, And, Compare, Eventually, FalseF, Formula, InBox, InCircle, InRegion, Not, Or, TrueF, Until,
)

#: Interval bounds above this are refused (they exceed any horizon and int64 masks).
MAX_BOUND = 10**9


class ParseError(ValueError):
    """Bad formula text. ``position`` is the 0-based character offset."""

    def __init__(self, message: str, position: int, text: str = "") -> None:
        self.position = position
        self.text = text
        super().__init__(f"position {position}: {message}")


@dataclass(frozen=True, slots=True)
class Token:
    kind: str  # 'num', 'word', 'op', 'end'
    text: str
    pos: int


_TOKEN = re.compile(
    r"""
    (?P<ws>\s+)
  | (?P<op>->|<=|>=|[()\[\],!&|<>])
  | (?P<num>[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<word>[A-Za-z_][A-Za-z0-9_]*)
    """,
    re.VERBOSE,
)


#: a NAME of the grammar (``in(NAME)``): the word token
NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def is_name(text: str) -> bool:
    """Whether ``in(text)`` can name a region."""
    return NAME.fullmatch(text) is not None


def tokenize(text: str) -> list[Token]:
    tokens: list[Token] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise ParseError(f"unexpected character {text[pos]!r}", pos, text)
        kind = m.lastgroup
        if kind != "ws":
            tokens.append(Token(kind, m.group(), pos))  # type: ignore[arg-type]
        pos = m.end()
    tokens.append(Token("end", "", len(text)))
    return tokens


def _describe(tok: Token) -> str:
    return "end of input" if tok.kind == "end" else repr(tok.text)


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = tokenize(text)
        self.i = 0
        self.brackets = 0

    # ---- token helpers ----
    @property
    def tok(self) -> Token:
        return self.tokens[self.i]

    def error(self, expected: str, tok: Token | None = None) -> ParseError:
        tok = tok or self.tok
        return ParseError(f"expected {expected}, found {_describe(tok)}", tok.pos, self.text)

    def accept(self, text: str) -> bool:
        if self.tok.text == text and self.tok.kind in ("op", "word"):
            self.i += 1
            return True
        return False

    def expect(self, text: str, what: str | None = None) -> Token:
        tok = self.tok
        if not self.accept(text):
            raise self.error(what or repr(text))
        return tok

    # ---- grammar ----
    def parse(self) -> Formula:
        phi = self.implies()
        if self.tok.kind != "end":
            raise self.error("an operator ('&', '|', '->', 'U') or end of input")
        d = depth(phi)
        if d > MAX_DEPTH:
            raise ParseError(f"formula nests {d} levels deep; at most {MAX_DEPTH} are supported", 0, self.text)
        return phi

    def implies(self) -> Formula:
        left = self.or_()
        if self.accept("->"):
            right = self.or_()
            return Or(Not(left), right)
        return left

    def or_(self) -> Formula:
        phi = self.and_()
        while self.accept("|"):
            phi = Or(phi, self.and_())
        return phi

    def and_(self) -> Formula:
        phi = self.until()
        while self.accept("&"):
            phi = And(phi, self.until())
        return phi

    def until(self) -> Formula:
        left = self.unary()
        if self.tok.kind == "word" and self.tok.text == "U":
            self.i += 1
            a, b = self.interval()
            right = self.unary()
            return Until(a, b, left, right)
        return left

    def unary(self) -> Formula:
        # Prefix operators in a loop: '!!!!...' never recurses.
        prefix: list[tuple[str, int, int]] = []
        while True:
            tok = self.tok
            if tok.kind == "op" and tok.text == "!":
                self.i += 1
                prefix.append(("!", 0, 0))
                if len(prefix) > MAX_DEPTH:
                    raise ParseError(f"more than {MAX_DEPTH} nested operators", tok.pos, self.text)
            elif tok.kind == "word" and tok.text in ("F", "G"):
                self.i += 1
                a, b = self.interval()
                prefix.append((tok.text, a, b))
                if len(prefix) > MAX_DEPTH:
                    raise ParseError(f"more than {MAX_DEPTH} nested operators", tok.pos, self.text)
            else:
                break
        phi = self.atom()
        for op, a, b in reversed(prefix):
            phi = Not(phi) if op == "!" else (Eventually(a, b, phi) if op == "F" else Always(a, b, phi))
        return phi

    def atom(self) -> Formula:
        tok = self.tok
        if tok.kind == "word":
            if tok.text == "true":
                self.i += 1
                return TrueF()
            if tok.text == "false":
                self.i += 1
                return FalseF()
            if tok.text == "in":
                self.i += 1
                return self.region()
            if tok.text == "in_circle":
                self.i += 1
                return self.circle()
            if tok.text == "x":
                self.i += 1
                return self.comparison()
        if tok.kind == "op" and tok.text == "(":
            self.i += 1
            self.brackets += 1
            if self.brackets > MAX_DEPTH:
                raise ParseError(f"brackets nest deeper than {MAX_DEPTH} levels", tok.pos, self.text)
            phi = self.implies()
            self.expect(")", "')'")
            self.brackets -= 1
            return phi
        raise self.error("a formula ('!', 'F', 'G', '(', 'in', 'in_circle', 'x', 'true' or 'false')")

    def interval(self) -> tuple[int, int]:
        start = self.expect("[", "'[' opening an interval")
        a = self.integer("interval lower bound")
        self.expect(",", "',' in an interval")
        b = self.integer("interval upper bound")
        self.expect("]", "']' closing an interval")
        if a > b:
            raise ParseError(f"interval [{a},{b}] has lower bound above upper bound", start.pos, self.text)
        return a, b

    def integer(self, what: str) -> int:
        tok = self.tok
        if tok.kind != "num" or not tok.text.isdigit():
            raise self.error(f"a non-negative integer ({what})")
        value = int(tok.text) if len(tok.text) <= 12 else MAX_BOUND + 1  # int() refuses >4300 digits
        if value > MAX_BOUND:
            shown = tok.text if len(tok.text) <= 20 else tok.text[:12] + "..."
            raise ParseError(f"{what} {shown} exceeds the limit {MAX_BOUND}", tok.pos, self.text)
        self.i += 1
        return value

    def number(self) -> float:
        tok = self.tok
        if tok.kind != "num":
            raise self.error("a number")
        value = float(tok.text)
        if not math.isfinite(value):
            raise ParseError(f"number {tok.text} is not finite", tok.pos, self.text)
        self.i += 1
        return value

    def region(self) -> Formula:
        self.expect("(", "'(' after 'in'")
        tok = self.tok
        if tok.kind == "word":
            self.i += 1
            self.expect(")", "')' after a region name")
            return InRegion(tok.text)
        if tok.kind != "num":
            raise self.error("a region name or four numbers x0, x1, y0, y1")
        vals = [self.number()]
        for _ in range(3):
            self.expect(",", "',' between box bounds (a box has four numbers)")
            vals.append(self.number())
        self.expect(")", "')' after four box bounds")
        x0, x1, y0, y1 = vals
        if x0 > x1 or y0 > y1:
            raise ParseError(f"box {vals} is empty: need x0 <= x1 and y0 <= y1", tok.pos, self.text)
        return InBox(x0, x1, y0, y1)

    def circle(self) -> Formula:
        """``in_circle(cx, cy, r)``, after the word: three numbers, r > 0."""
        start = self.expect("(", "'(' after 'in_circle'")
        vals = [self.number()]
        for _ in range(2):
            self.expect(",", "',' between circle numbers (a circle has three: cx, cy, r)")
            vals.append(self.number())
        self.expect(")", "')' after a circle's three numbers")
        if not vals[2] > 0:
            raise ParseError(f"circle {vals} has radius {vals[2]}: need r > 0", start.pos, self.text)
        return InCircle(*vals)

    def comparison(self) -> Formula:
        self.expect("[", "'[' after 'x'")
        index = self.integer("state index")
        self.expect("]", "']' after the state index")
        tok = self.tok
        if tok.kind != "op" or tok.text not in (">", ">=", "<", "<="):
            raise self.error("a comparison ('>', '>=', '<', '<=')")
        self.i += 1
        return Compare(index, tok.text, self.number())


def parse(text: str) -> Formula:
    """Parse formula text (the grammar: README, Formulas). Raises ParseError."""
    if not isinstance(text, str):
        raise ParseError(f"formula must be text, got {type(text).__name__}", 0, "")
    return _Parser(text).parse()
