"""Perception study: datasets, training, evaluation and the shipped front-ends (``load_front_end``)."""

from .frontend import ORACLE, FrontEnd, OracleFrontEnd
from .loader import load_front_end

__all__ = ["ORACLE", "FrontEnd", "OracleFrontEnd", "load_front_end"]
