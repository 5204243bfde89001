"""The STL language core: syntax, parser, printer and semantics.

Backends: exact numpy (``stl.robustness``), smooth torch (``stl.smooth_torch``)
and smooth CasADi (``stl.smooth_casadi``); the last two are imported on demand.
"""

from stl.exact import robustness, robustness_batch, robustness_signal
from stl.measures import depth, max_state_index, region_names
from stl.parser import ParseError, parse
from stl.printer import to_text
from stl.regions import check_regions
from stl.syntax import (
    MAX_DEPTH, Always, And, Circle, Compare, Eventually, FalseF, Formula, InBox, InCircle, InRegion, Not, Or, TrueF,
    Until, check_box,
)

__all__ = [
    "Always", "And", "Circle", "Compare", "Eventually", "FalseF", "Formula", "InBox", "InCircle", "InRegion", "MAX_DEPTH",
    "Not", "Or", "ParseError", "TrueF", "Until", "check_box", "check_regions", "depth",
    "max_state_index", "parse", "region_names", "robustness", "robustness_batch",
    "robustness_signal", "to_text",
]
