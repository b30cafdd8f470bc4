"""Perception study: datasets, training, evaluation and the shipped front-ends (``load_front_end``)."""

from .frontend import FRONT_END_NAMES, ORACLE, FrontEnd, OracleFrontEnd
from .loader import load_front_end

__all__ = ["FRONT_END_NAMES", "ORACLE", "FrontEnd", "OracleFrontEnd", "load_front_end"]
