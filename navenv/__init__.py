"""navenv: learning when to communicate in uncertain networked control systems.

The navigator architecture (ideal model, navigator, DOB control generator, uncertain plant) as
a batched simulator, with a PettingZoo environment in which agents learn when to broadcast.
"""

from navenv import algorithms, analysis, errors, graph, scenarios, triggers, uncertainty
from navenv.model import AgentModel
from navenv.network import Network
from navenv.simulator import Trajectory, simulate

__all__ = [
    "AgentModel",
    "Network",
    "Trajectory",
    "algorithms",
    "analysis",
    "errors",
    "graph",
    "scenarios",
    "simulate",
    "triggers",
    "uncertainty",
]

__version__ = "0.1.0"
