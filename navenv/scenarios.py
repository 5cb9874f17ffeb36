"""Ready-made networks: the paper's Section VI experiment and a few others.

Every function returns a :class:`navenv.network.Network`; ``make_scenario(name, **kw)`` looks one
up by name (the environment and the command-line tools use it), and ``register_scenario`` adds
one of your own.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

from navenv.algorithms import Consensus, Formation, Stabilization
from navenv.errors import ArgumentTypeError, InvalidArgumentError, UnknownNameError
from navenv.graph import line, make_graph
from navenv.model import AgentModel
from navenv.network import Network

__all__ = [
    "consensus",
    "double_integrator",
    "formation",
    "make_scenario",
    "paper",
    "register_scenario",
    "scenario_names",
    "scenario_parameters",
    "stabilization",
]


def paper(uncertainty="quadratic", omega: float = 30.0, *, form: str = "own") -> Network:
    """Section VI: 4 scalar agents of Example 1/2 on the line 1-2-3-4, F = omega / (s + omega).

    ``uncertainty`` is ``"quadratic"`` (Experiment 1), ``"paper_I"`` or ``"paper_II"``
    (Experiment 2), or any uncertainty accepted by :class:`Network`; ``form`` the consensus
    form (``"own"``, the paper's simulations, or ``"ideal"``).
    """
    return Network(
        models=AgentModel.scalar(), graph=line(4), algorithm=Consensus(form),
        uncertainty=uncertainty, omega=omega, name="paper",
    )  # fmt: skip


def consensus(num_agents: int = 10, graph="ring", *, uncertainty="quadratic", omega=30.0,
              form: str = "own", seed: int | None = 0) -> Network:
    """Scalar-agent consensus on a named graph (``ring``, ``grid``, ``random_geometric``, ...)."""
    g = make_graph(graph, num_agents, seed=seed)
    return Network(models=AgentModel.scalar(), graph=g, algorithm=Consensus(form),
                   uncertainty=uncertainty, omega=omega, name=f"consensus-{g.name or 'graph'}")


def formation(num_agents: int = 4, spacing: float = 1.0, *, uncertainty="quadratic",
              omega=30.0) -> Network:
    """Scalar agents on a line graph reaching evenly spaced outputs ``c + spacing * i``."""
    offsets = [spacing * i for i in range(num_agents)]
    return Network(models=AgentModel.scalar(), graph=line(num_agents),
                   algorithm=Formation(offsets), uncertainty=uncertainty, omega=omega,
                   name="formation")


def stabilization(num_agents: int = 4, graph="line", *, gain: float = 2.0, coupling: float = 0.5,
                  uncertainty="quadratic", omega=30.0) -> Network:
    """Interconnected stabilization with an exponentially stable ideal system (Prop. 5.1)."""
    g = make_graph(graph, num_agents)
    return Network(models=AgentModel.scalar(), graph=g,
                   algorithm=Stabilization(gain=gain, coupling=coupling),
                   uncertainty=uncertainty, omega=omega, name="stabilization")


def double_integrator(num_agents: int = 4, *, uncertainty="quadratic", omega=30.0) -> Network:
    """Double integrators ``p' = v, v' = u`` with ``y = p + v`` in own-broadcast consensus."""
    return Network(models=AgentModel.double_integrator(), graph=line(num_agents),
                   algorithm=Consensus("own"), uncertainty=uncertainty, omega=omega,
                   name="double_integrator")


_SCENARIOS: dict[str, Callable[..., Network]] = {
    "paper": paper,
    "consensus": consensus,
    "formation": formation,
    "stabilization": stabilization,
    "double_integrator": double_integrator,
}


def scenario_names() -> list[str]:
    """Names accepted by :func:`make_scenario`."""
    return sorted(_SCENARIOS)


def register_scenario(name: str, factory: Callable[..., Network], *,
                      overwrite: bool = False) -> None:
    """Make ``factory(**kwargs) -> Network`` available by ``name`` everywhere a scenario name
    is taken in this process (``make_scenario``, the env's ``scenario=``, ``train.evaluate``'s
    functions). A CLI started in another process knows the name only if the module that
    registers it is imported first (``python -c "import mymodule; from train.evaluate import
    main; main()" --scenario NAME``)."""
    if not isinstance(name, str) or not name:
        raise ArgumentTypeError(f"name: expected a non-empty string, got {name!r}")
    if not callable(factory):
        raise ArgumentTypeError(f"factory: expected a callable returning a Network, got "
                                f"{factory!r}")  # fmt: skip
    if name in _SCENARIOS and not overwrite:
        raise InvalidArgumentError(
            f"scenario {name!r} is already registered; pass overwrite=True to replace it"
        )
    _SCENARIOS[name] = factory


def _factory(name) -> Callable[..., Network]:
    if not isinstance(name, str):
        raise ArgumentTypeError(f"scenario: expected a name, got {name!r}")
    try:
        return _SCENARIOS[name]
    except KeyError:
        raise UnknownNameError(
            f"scenario: unknown {name!r}; valid are {scenario_names()}"
        ) from None


def scenario_parameters(name: str) -> list[str]:
    """The keyword arguments the scenario ``name`` takes."""
    return list(inspect.signature(_factory(name)).parameters)


def make_scenario(name: str, **kwargs) -> Network:
    """The scenario ``name`` built with ``kwargs``."""
    return _factory(name)(**kwargs)
