"""Real-data loaders: Argoverse 2 and the INTERACTION format, to scenarios.

Each loader returns ``(scenarios, report)``: the scenario windows (2 s of history and 6 s of
ground truth of every moving vehicle, with candidate goal paths and the oracle goal) and a
:class:`~compare.loaders.common.SkipReport` of what was skipped and why. Windowing rules are in
:mod:`compare.loaders.common`.
"""

from compare.loaders.av2 import load_av2, read_av2_map
from compare.loaders.common import SkipReport, Track, build_scenarios, estimate_kinematics
from compare.loaders.interaction import load_interaction, read_lanelet2_map

__all__ = [
    "SkipReport",
    "Track",
    "build_scenarios",
    "estimate_kinematics",
    "load_av2",
    "load_interaction",
    "read_av2_map",
    "read_lanelet2_map",
]
