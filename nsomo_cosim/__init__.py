"""nsomo-cosim: momentum observers (GM, SOMO, NSOMO), time-varying dynamic
threshold and collision detection, as co-simulation blocks.

Data flow: plant -> sensors -> model terms (p, beta) -> observer ->
threshold/detector -> controller.
"""

from .block import Block
from .master import Master, Result
from .observers import GM, NSOMO, SOMO, GMParams, NSOMOParams, SOMOParams, make_observer, run_observer
from .robot_model import TwoLinkArm, TwoLinkParams

__version__ = "0.1.0"

__all__ = [
    "Block",
    "Master",
    "Result",
    "GM",
    "SOMO",
    "NSOMO",
    "GMParams",
    "SOMOParams",
    "NSOMOParams",
    "make_observer",
    "run_observer",
    "TwoLinkArm",
    "TwoLinkParams",
]
