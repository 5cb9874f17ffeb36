"""Meta-test (like python-control's ``kwargs_test.py``): no public callable accepts an unknown
keyword argument silently.

The public API is walked (``navenv.__all__`` and its submodules, the environment modules,
``agents.*``, ``train.evaluate``, ``train.ppo`` with ``train.ppo_config`` and
``train.ppo_checkpoint``, ``train.vecenv``: their ``__all__``). Every public function and class
constructor, every alternative constructor (class- and staticmethods) and every public method
that takes ``**kwargs`` is called with minimal valid
arguments from the table below plus ``bogus_kwarg=1``, and must raise ``TypeError`` (a subclass
such as :class:`navenv.errors.ArgumentTypeError` is fine). Python raises that by itself for a
signature without ``**kwargs`` (before the body runs, so those calls are cheap and have no side
effect); a callable that takes ``**kwargs`` must also name the unknown key in its message.

A callable that the walk finds and the table does not know fails ``test_every_public_callable
_has_a_case``: add a case (or, when construction is impractical, a reason to ``SKIP``).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import types

import numpy as np
import pytest

BOGUS = "bogus_kwarg"

MODULES = (
    "navenv", "navenv.graph", "navenv.model", "navenv.algorithms", "navenv.uncertainty",
    "navenv.triggers", "navenv.network", "navenv.simulator", "navenv.analysis", "navenv.channels",
    "navenv.scenarios", "navenv.ncs_v0", "navenv.env_core", "navenv.errors", "agents",
    "agents.base", "agents.baselines", "agents.sb3", "agents.spec", "train.evaluate",
    "train.ppo", "train.ppo_config", "train.ppo_checkpoint", "train.vecenv",
)  # fmt: skip
PROJECT = ("navenv", "agents", "train")


# ---------------------------------------------------------------------------------------------
# Discovery
# ---------------------------------------------------------------------------------------------
def _public_names(module) -> list[str]:
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in dir(module) if not n.startswith("_")]
    return list(names)


def _key(obj) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _takes_var_keyword(obj) -> bool:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):  # builtins (exception classes): no **kwargs
        return False
    return any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())


def _in_project(obj) -> bool:
    return getattr(obj, "__module__", "").split(".")[0] in PROJECT


def discover() -> dict[str, object]:
    """Canonical name -> callable for everything this meta-test must cover."""
    found: dict[str, object] = {}
    for mod_name in MODULES:
        module = importlib.import_module(mod_name)
        for name in _public_names(module):
            obj = getattr(module, name)
            if isinstance(obj, types.ModuleType) or not callable(obj) or not _in_project(obj):
                continue
            found.setdefault(_key(obj), obj)
            if not inspect.isclass(obj):
                continue
            # Alternative constructors, and public methods taking **kwargs, of the class and of
            # its project base classes (looked up on the class: behaviour may be overridden).
            seen: set[str] = set()
            for klass in obj.__mro__:
                if not _in_project(klass):
                    continue
                for attr, raw in vars(klass).items():
                    if attr.startswith("_") or attr in seen:
                        continue
                    seen.add(attr)
                    if isinstance(raw, classmethod | staticmethod):
                        found.setdefault(f"{_key(obj)}.{attr}", getattr(obj, attr))
                    elif inspect.isfunction(raw) and _takes_var_keyword(raw):
                        found.setdefault(f"{_key(obj)}.{attr}", raw)
    return found


# ---------------------------------------------------------------------------------------------
# Shared valid objects (built lazily, once)
# ---------------------------------------------------------------------------------------------
@functools.cache
def _net():
    from navenv.scenarios import paper

    return paper()


@functools.cache
def _model():
    from navenv import AgentModel

    return AgentModel.scalar()


@functools.cache
def _core():
    from navenv.env_core import NCSCore

    return NCSCore(1, max_cycles=2)


@functools.cache
def _traj():
    import navenv
    from navenv.triggers import Event

    return navenv.simulate(_net(), Event(0.4), np.zeros(4), 0.01)


@functools.cache
def _state():
    from navenv.simulator import initial_state

    net = _net()
    unc = net.sample_uncertainty(np.random.default_rng(0))[None]
    return initial_state(net, np.zeros((1, 4, 1)), unc, 4)


def _fields(instance) -> dict:
    return {f.name: getattr(instance, f.name) for f in dataclasses.fields(instance) if f.init}


SIGNALS = {
    "t": 0.0, "gap_inf": np.zeros(4), "last_time": np.zeros(4), "lap_hat_inf": np.zeros(4),
    "gap_norm2": 0.0, "lap_y_norm2": 0.0, "lapnorm": 1.0, "dt": 1e-3, "N": 4,
    "gap_sq": np.zeros(4), "held_spread": np.zeros(4), "degree": np.ones(4), "eta": np.ones(4),
    "acked_at": np.zeros(4),
}  # fmt: skip


class _FakeSB3Model:
    """What SB3Policy's constructor reads from a model: its spaces."""

    def __init__(self):
        from gymnasium import spaces

        self.observation_space = spaces.Box(-1.0, 1.0, (_core().obs_dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)


def _results():
    return {"event:0.4": {"broadcast_rate": 1.0, "nav_ideal_error_mean": 0.1, "sweep": "s"}}


def _call(target, *args, **kwargs):
    return target, args, kwargs


def _obj(path: str):
    mod, _, name = path.rpartition(".")
    return getattr(importlib.import_module(mod), name)


# ---------------------------------------------------------------------------------------------
# The table: canonical name -> () -> (callable, args, kwargs), all valid
# ---------------------------------------------------------------------------------------------
def _cases() -> dict:
    from navenv import errors, graph, model, network, simulator, triggers, uncertainty
    from navenv import algorithms as alg
    from navenv import analysis as an
    from navenv import env_core as ec

    G, U, T = graph.Graph, uncertainty, triggers
    ring = graph.ring(4)
    cases = {
        # navenv.graph
        "navenv.graph.Graph": lambda: _call(G, ring.num_nodes, ring.src, ring.dst, ring.weight),
        "navenv.graph.Graph.from_edges": lambda: _call(G.from_edges, [(0, 1), (1, 2)]),
        "navenv.graph.Graph.from_adjacency": lambda: _call(G.from_adjacency, [[0, 1], [1, 0]]),
        "navenv.graph.Graph.from_networkx": lambda: _call(
            G.from_networkx, pytest.importorskip("networkx").path_graph(3)
        ),
        "navenv.graph.Graph.line": lambda: _call(G.line, 3),
        "navenv.graph.Graph.ring": lambda: _call(G.ring, 3),
        "navenv.graph.Graph.star": lambda: _call(G.star, 3),
        "navenv.graph.Graph.complete": lambda: _call(G.complete, 3),
        "navenv.graph.Graph.grid": lambda: _call(G.grid, 2, 2),
        "navenv.graph.Graph.random_geometric": lambda: _call(G.random_geometric, 5, 0.8, seed=0),
        # (navenv.graph.line, ring, ... are these classmethods, bound: one entry each.)
        "navenv.graph.make_graph": lambda: _call(graph.make_graph, "ring", 4),
        # navenv.model
        "navenv.model.AgentModel": lambda: _call(model.AgentModel, 0.0, 1.0, 1.0, -1.0),
        "navenv.model.AgentModel.scalar": lambda: _call(model.AgentModel.scalar),
        "navenv.model.AgentModel.random": lambda: _call(model.AgentModel.random, 1, 1, seed=0),
        "navenv.model.AgentModel.double_integrator": lambda: _call(
            model.AgentModel.double_integrator
        ),
        "navenv.model.as_matrix": lambda: _call(model.as_matrix, 1.0, "x"),
        # navenv.algorithms
        "navenv.algorithms.Algorithm": lambda: _call(alg.Algorithm),
        "navenv.algorithms.AlgorithmMatrices": lambda: _call(
            alg.AlgorithmMatrices, **_fields(_net().matrices)
        ),
        "navenv.algorithms.Consensus": lambda: _call(alg.Consensus, "own"),
        "navenv.algorithms.Formation": lambda: _call(alg.Formation, [0.0, 1.0, 2.0, 3.0]),
        "navenv.algorithms.LinearAlgorithm": lambda: _call(alg.LinearAlgorithm, Hy=-1.0),
        "navenv.algorithms.Stabilization": lambda: _call(alg.Stabilization),
        # navenv.uncertainty
        "navenv.uncertainty.Bias": lambda: _call(U.Bias, 0.1),
        "navenv.uncertainty.Callback": lambda: _call(U.Callback, lambda t, y: 0 * y),
        "navenv.uncertainty.Compiled": lambda: _call(U.Compiled, _compiled_term, (0.1,)),
        "navenv.uncertainty.Coupling": lambda: _call(U.Coupling, 0.1, "tanh"),
        "navenv.uncertainty.Linear": lambda: _call(U.Linear, 0.1),
        "navenv.uncertainty.PaperI": lambda: _call(U.PaperI),
        "navenv.uncertainty.PaperII": lambda: _call(U.PaperII),
        "navenv.uncertainty.Sinusoid": lambda: _call(U.Sinusoid, 1.0, 2.0),
        "navenv.uncertainty.Sum": lambda: _call(U.Sum, U.Zero(), U.Bias(0.1)),
        "navenv.uncertainty.Uncertainty": lambda: _call(U.Uncertainty),
        "navenv.uncertainty.Uniform": lambda: _call(U.Uniform, 0.0, 1.0),
        "navenv.uncertainty.Zero": lambda: _call(U.Zero),
        "navenv.uncertainty.make_uncertainty": lambda: _call(U.make_uncertainty, "zero"),
        "navenv.uncertainty.quadratic": lambda: _call(U.quadratic),
        # Binding fails before the body runs: nothing is registered.
        "navenv.uncertainty.register_uncertainty": lambda: _call(
            U.register_uncertainty, "kwargs-test", U.Zero
        ),
        "navenv.uncertainty.uncertainty_names": lambda: _call(U.uncertainty_names),
        # navenv.triggers
        "navenv.triggers.Centralized": lambda: _call(T.Centralized, 0.2),
        "navenv.triggers.DecayingEvent": lambda: _call(T.DecayingEvent, 0.1, 0.5, 0.5),
        "navenv.triggers.Event": lambda: _call(T.Event, 0.4),
        "navenv.triggers.Never": lambda: _call(T.Never),
        "navenv.triggers.Periodic": lambda: _call(T.Periodic, 0.5),
        "navenv.triggers.StateEvent": lambda: _call(T.StateEvent, 0.1, 0.2),
        "navenv.triggers.Trigger": lambda: _call(T.Trigger),
        "navenv.triggers.sampled": lambda: _call(T.sampled, T.Event(0.4), 0.01),
        "navenv.triggers.Combined": lambda: _call(T.Combined, 0.1, 0.5, 0.5, 0.2),
        "navenv.triggers.Dynamic": lambda: _call(T.Dynamic, 0.03, 0.5, 1.0, 2.0, 0.5, 0.1),
        "navenv.triggers.DynamicAssumptionError": lambda: _call(T.DynamicAssumptionError, "msg"),
        "navenv.triggers.make_trigger": lambda: _call(T.make_trigger, "event:0.4"),
        "navenv.triggers.Plugin": lambda: _call(T.Plugin, _plugin_rule, (0.1,)),
        "navenv.triggers.Resend": lambda: _call(T.Resend, 0.1, 0.2, 0.1),
        "navenv.triggers.register_trigger": lambda: _call(T.register_trigger, "kwargs_case",
                                                          _plugin_rule, ("eps",)),
        "navenv.triggers.on_register": lambda: _call(T.on_register, lambda name: None),
        # Binding fails before the body runs: no handler is attached.
        "navenv._compile_notice.log_to_stderr": lambda: _call(_obj("navenv.log_to_stderr")),
        # navenv.channels
        "navenv.channels.BernoulliLoss": lambda: _call(_obj("navenv.channels.BernoulliLoss"), 0.1),
        "navenv.channels.Channel": lambda: _call(_obj("navenv.channels.Channel")),
        "navenv.channels.Acks": lambda: _call(_obj("navenv.channels.Acks")),
        "navenv.channels.Delay": lambda: _call(_obj("navenv.channels.Delay"), 0.1),
        "navenv.channels.DelayToleranceWarning": lambda: _call(
            _obj("navenv.channels.DelayToleranceWarning"), "msg"
        ),
        "navenv.channels.ExponentialDelay": lambda: _call(
            _obj("navenv.channels.ExponentialDelay"), 0.05, 0.2
        ),
        "navenv.channels.GilbertElliott": lambda: _call(_obj("navenv.channels.GilbertElliott"),
                                                        0.1, 0.3),
        "navenv.channels.Ideal": lambda: _call(_obj("navenv.channels.Ideal")),
        "navenv.channels.UniformDelay": lambda: _call(_obj("navenv.channels.UniformDelay"), 0, 1),
        "navenv.channels.channel_names": lambda: _call(_obj("navenv.channels.channel_names")),
        "navenv.channels.check_delay_tolerance": lambda: _call(
            _obj("navenv.channels.check_delay_tolerance"), None, T.Event(0.4, eps_low=0.2), 1.0
        ),
        "navenv.channels.delay_tolerance": lambda: _call(
            _obj("navenv.channels.delay_tolerance"), 0.4, 0.2, 1.0
        ),
        "navenv.channels.links": lambda: _call(_obj("navenv.channels.links"), _net()),
        "navenv.channels.make_channel": lambda: _call(_obj("navenv.channels.make_channel"),
                                                      "delay:0.1"),
        "navenv.channels.navigator_rate": lambda: _call(_obj("navenv.channels.navigator_rate"),
                                                        np.zeros((2, 4, 1)), 1e-3),
        "navenv.channels.register_channel": lambda: _call(
            _obj("navenv.channels.register_channel"), "x", _obj("navenv.channels.Delay"), (1, 1)
        ),
        # navenv.network
        "navenv.network.Network": lambda: _call(network.Network, _model(), graph.line(4)),
        "navenv.network.Network.replace": lambda: _call(_net().replace, omega=10.0),
        "navenv.network.Packed": lambda: _call(network.Packed, **_fields(_net().packed)),
        # navenv.simulator
        "navenv.simulator.BatchState": lambda: _call(simulator.BatchState, **_fields(_state())),
        "navenv.simulator.Signals": lambda: _call(simulator.Signals, np.zeros((1, 4, 1)),
                                                  np.zeros((1, 4, 1))),
        "navenv.simulator.Trajectory": lambda: _call(simulator.Trajectory, **_fields(_traj())),
        "navenv.simulator.advance": lambda: _call(simulator.advance, _net(), _state(), 1, 1e-3,
                                                  T.Event(0.4)),
        "navenv.simulator.initial_state": lambda: _call(
            simulator.initial_state, _net(), np.zeros((1, 4, 1)),
            _net().sample_uncertainty(np.random.default_rng(0))[None],
        ),
        "navenv.simulator.simulate": lambda: _call(simulator.simulate, _net(), T.Event(0.4),
                                                   np.zeros(4), 0.01),
        # navenv.analysis
        "navenv.analysis.BoundResult": lambda: _call(an.BoundResult, 1.0, True, 0.5, ""),
        "navenv.analysis.dob_error_realization": lambda: _call(an.dob_error_realization,
                                                               _model(), 30.0),
        "navenv.analysis.dob_l1_norm": lambda: _call(an.dob_l1_norm, _model(), 30.0),
        "navenv.analysis.dob_loop_matrix": lambda: _call(an.dob_loop_matrix, _model(), 30.0),
        "navenv.analysis.error_bound": lambda: _call(
            an.error_bound, [_model()], 30.0, lipschitz=0.0, rho_y=1.0, f_max=1.0, b_delta=0.0
        ),
        "navenv.analysis.max_stable_substep": lambda: _call(an.max_stable_substep, _model(), 30.0),
        "navenv.analysis.rk4_stable_step": lambda: _call(an.rk4_stable_step, [-1.0]),
        "navenv.analysis.scalar_dob_l1_norm": lambda: _call(an.scalar_dob_l1_norm, 30.0),
        "navenv.analysis.stability_margin": lambda: _call(an.stability_margin, [_model()], 30.0,
                                                          0.0),
        "navenv.analysis.state_space_l1_norm": lambda: _call(an.state_space_l1_norm, -1.0, 1.0,
                                                             1.0),
        # navenv.scenarios
        "navenv.scenarios.consensus": lambda: _call(_obj("navenv.scenarios.consensus"), 4),
        "navenv.scenarios.double_integrator": lambda: _call(
            _obj("navenv.scenarios.double_integrator")
        ),
        "navenv.scenarios.formation": lambda: _call(_obj("navenv.scenarios.formation")),
        "navenv.scenarios.make_scenario": lambda: _call(_obj("navenv.scenarios.make_scenario"),
                                                        "paper"),
        "navenv.scenarios.paper": lambda: _call(_obj("navenv.scenarios.paper")),
        # Binding fails before the body runs: nothing is registered.
        "navenv.scenarios.register_scenario": lambda: _call(
            _obj("navenv.scenarios.register_scenario"), "kwargs-test",
            _obj("navenv.scenarios.paper"),
        ),
        "navenv.scenarios.scenario_parameters": lambda: _call(
            _obj("navenv.scenarios.scenario_parameters"), "paper"
        ),
        "navenv.scenarios.scenario_names": lambda: _call(_obj("navenv.scenarios.scenario_names")),
        "navenv.scenarios.stabilization": lambda: _call(_obj("navenv.scenarios.stabilization")),
        # navenv.ncs_v0
        "navenv.ncs_v0.NCSGymEnv": lambda: _call(_obj("navenv.ncs_v0.NCSGymEnv")),
        "navenv.ncs_v0.NCSParallelEnv": lambda: _call(_obj("navenv.ncs_v0.NCSParallelEnv")),
        "navenv.ncs_v0.batched_env": lambda: _call(_obj("navenv.ncs_v0.batched_env"), 2),
        "navenv.ncs_v0.env": lambda: _call(_obj("navenv.ncs_v0.env")),
        "navenv.ncs_v0.episode_on_core": lambda: _call(
            _obj("navenv.ncs_v0.episode_on_core"), _obj("agents.spec.make_policy")("event:0.4"), 0
        ),
        "navenv.ncs_v0.gym_env": lambda: _call(_obj("navenv.ncs_v0.gym_env")),
        "navenv.ncs_v0.parallel_env": lambda: _call(_obj("navenv.ncs_v0.parallel_env")),
        "navenv.ncs_v0.raw_env": lambda: _call(_obj("navenv.ncs_v0.raw_env")),
        # navenv.env_core
        "navenv.env_core.NCSConfig": lambda: _call(ec.NCSConfig, **_fields(_core().cfg)),
        "navenv.env_core.NCSConfig.make": lambda: _call(ec.NCSConfig.make, max_cycles=2),
        "navenv.env_core.NCSCore": lambda: _call(ec.NCSCore, 1),
        "navenv.env_core.ObservationLayout": lambda: _call(ec.ObservationLayout,
                                                           **_fields(_core().layout)),
        "navenv.env_core.ObservationLayout.build": lambda: _call(ec.ObservationLayout.build, 1,
                                                                 2, False),
        # agents
        "agents.base.Binding": lambda: _call(
            _obj("agents.base.Binding"), **_fields(_obj("agents.base.Binding").from_core(_core()))
        ),
        "agents.base.Binding.from_core": lambda: _call(_obj("agents.base.Binding").from_core,
                                                       _core()),
        "agents.base.NativeBase": lambda: _call(_obj("agents.base.NativeBase")),
        "agents.base.Policy": lambda: _call(_obj("agents.base.Policy")),
        "agents.base.PolicyModeError": lambda: _call(_obj("agents.base.PolicyModeError"), "msg"),
        "agents.base.core_of": lambda: _call(_obj("agents.base.core_of"), _core()),
        "agents.baselines.Always": lambda: _call(_obj("agents.baselines.Always")),
        "agents.baselines.Centralized": lambda: _call(_obj("agents.baselines.Centralized"), 0.2),
        "agents.baselines.DecayingTrigger": lambda: _call(_obj("agents.baselines.DecayingTrigger"),
                                                          0.1, 0.5, 0.5),
        "agents.baselines.EventTrigger": lambda: _call(_obj("agents.baselines.EventTrigger"), 0.4),
        "agents.baselines.ResendTrigger": lambda: _call(_obj("agents.baselines.ResendTrigger"),
                                                        0.1, 0.2),
        "agents.baselines.GatedResend": lambda: _call(_obj("agents.baselines.GatedResend"),
                                                      0.1, 0.5, 0.5, 0.2, 0.2, 0.05),
        "agents.baselines.with_force": lambda: _call(_obj("agents.baselines.with_force"),
                                                     np.zeros((1, 4)), np.zeros((1, 4), bool)),
        "agents.baselines.unacked_after": lambda: _call(
            _obj("agents.baselines.unacked_after"), np.zeros((1, 4, 14)),
            _obj("navenv.env_core.NCSCore")(1, channel="acks", observe_acks=True).layout, 0.2),
        "agents.baselines.CombinedTrigger": lambda: _call(
            _obj("agents.baselines.CombinedTrigger"), 0.1, 0.5, 0.5, 0.2
        ),
        "agents.baselines.DynamicTrigger": lambda: _call(
            _obj("agents.baselines.DynamicTrigger"), 0.03, 0.5, 1.0, 2.0, 0.5, 0.1
        ),
        "agents.baselines.Never": lambda: _call(_obj("agents.baselines.Never")),
        "agents.baselines.Periodic": lambda: _call(_obj("agents.baselines.Periodic"), 0.5),
        "agents.baselines.Random": lambda: _call(_obj("agents.baselines.Random"), 0.5),
        "agents.baselines.StateTrigger": lambda: _call(_obj("agents.baselines.StateTrigger"),
                                                       0.1, 0.2),
        "agents.baselines.TriggerPolicy": lambda: _call(_obj("agents.baselines.TriggerPolicy"),
                                                        T.Event(0.4), 0.4),
        "agents.sb3.SB3Policy": lambda: _call(_obj("agents.sb3.SB3Policy"), _FakeSB3Model()),
        # Binding fails before the body runs: no file is read.
        "agents.sb3.SB3Policy.load": lambda: _call(_obj("agents.sb3.SB3Policy").load,
                                                   "no-such-model.zip"),
        "agents.spec.make_policy": lambda: _call(_obj("agents.spec.make_policy"), "event:0.4"),
        "agents.spec.parse_sweep": lambda: _call(_obj("agents.spec.parse_sweep"),
                                                 "event:0.01..2:3"),
        "agents.spec.sweep_names": lambda: _call(_obj("agents.spec.sweep_names"),
                                                 "event:0.01..2:3"),
        # (binding fails first: nothing is registered)
        "agents.spec.register_policy_loader": lambda: _call(
            _obj("agents.spec.register_policy_loader"), "kwargs_test_never", lambda path: None
        ),
        # train.evaluate (binding fails first: no evaluation, plot or file is made)
        "train.evaluate.Envelope": lambda: _call(_obj("train.evaluate.Envelope"), []),
        "train.evaluate.envelope": lambda: _call(_obj("train.evaluate.envelope"), _results()),
        "train.evaluate.evaluate": lambda: _call(_obj("train.evaluate.evaluate"), ["never"],
                                                 episodes=1, max_cycles=2),
        "train.evaluate.format_table": lambda: _call(_obj("train.evaluate.format_table"), {}),
        "train.evaluate.best_analytic_return": lambda: _call(
            _obj("train.evaluate.best_analytic_return"), {}, {}
        ),
        "train.evaluate.format_best_returns": lambda: _call(
            _obj("train.evaluate.format_best_returns"), {}
        ),
        "train.evaluate.main": lambda: _call(_obj("train.evaluate.main"), ["never"]),
        "train.evaluate.pareto_plot": lambda: _call(_obj("train.evaluate.pareto_plot"),
                                                    _results(), "never-written.png"),
        "train.evaluate.write_csv": lambda: _call(_obj("train.evaluate.write_csv"), {},
                                                  "never-written.csv"),
        "train.evaluate.write_json": lambda: _call(_obj("train.evaluate.write_json"), {},
                                                   "never-written.json"),
        # train.ppo, train.ppo_config, train.ppo_checkpoint (binding fails first: nothing is
        # trained or written)
        "train.ppo_config.PPOConfig": lambda: _call(_obj("train.ppo_config.PPOConfig")),
        "train.ppo_checkpoint.CheckpointError": lambda: _call(
            _obj("train.ppo_checkpoint.CheckpointError"), "msg"
        ),
        "train.ppo_checkpoint.CheckpointNotFoundError": lambda: _call(
            _obj("train.ppo_checkpoint.CheckpointNotFoundError"), "msg"
        ),
        "train.ppo_checkpoint.load_checkpoint": lambda: _call(
            _obj("train.ppo_checkpoint.load_checkpoint"), "none"
        ),
        "train.ppo.resume": lambda: _call(_obj("train.ppo.resume"), "none"),
        "train.ppo.analytic_baselines": lambda: _call(_obj("train.ppo.analytic_baselines"),
                                                      _obj("train.ppo.PPOConfig")()),
        "train.ppo_config.build_parser": lambda: _call(_obj("train.ppo_config.build_parser")),
        "train.ppo_config.env_kwargs": lambda: _call(_obj("train.ppo_config.env_kwargs"),
                                                     _obj("train.ppo.PPOConfig")()),
        "train.ppo_config.field_docs": lambda: _call(_obj("train.ppo_config.field_docs")),
        "train.ppo_config.load_config_file": lambda: _call(
            _obj("train.ppo_config.load_config_file"), "no-such-file.toml"
        ),
        "train.ppo.main": lambda: _call(_obj("train.ppo.main"), ["--total-timesteps", "1"]),
        "train.ppo_config.parse_config": lambda: _call(_obj("train.ppo_config.parse_config"), []),
        "train.ppo.train": lambda: _call(_obj("train.ppo.train"), _obj("train.ppo.PPOConfig")()),
        # train.vecenv
        "train.vecenv.vec_env_state": lambda: _call(_obj("train.vecenv.vec_env_state"), None),
        "train.vecenv.set_vec_env_state": lambda: _call(_obj("train.vecenv.set_vec_env_state"),
                                                        None, []),
        "train.vecenv.NCSVecEnv": lambda: _call(_obj("train.vecenv.NCSVecEnv"), 1, max_cycles=2),
        "train.vecenv.NCSVecEnv.env_method": lambda: _call(
            _obj("train.vecenv.NCSVecEnv")(1, max_cycles=2).env_method, "seed", 0
        ),
    }
    for name in errors.__all__:
        cases[f"navenv.errors.{name}"] = functools.partial(_call, getattr(errors, name), "msg")
    # Trigger.kernel_rows: a classmethod from the (N, k) parameter columns (Plugin's is a
    # method: its rows hold the instance's initial state).
    for cls_name in _TRIGGERS:
        cls = getattr(T, cls_name)
        if not isinstance(inspect.getattr_static(cls, "kernel_rows"), classmethod):
            continue
        cases[f"navenv.triggers.{cls_name}.kernel_rows"] = functools.partial(
            lambda cls: _call(cls.kernel_rows, np.ones((4, len(getattr(cls, "PARAMS", "k"))))), cls
        )
    # Trigger.phi / Trigger.fires: the numpy form of each trigger rule, with every signal given.
    for cls_name, make in _TRIGGERS.items():
        for method in ("phi", "fires"):
            if not _takes_var_keyword(getattr(getattr(T, cls_name), method)):
                continue  # not a **kwargs method: not listed by the walk (see EXTRA)
            key = f"navenv.triggers.{cls_name}.{method}"
            cases[key] = functools.partial(
                lambda make, method: _call(getattr(make(), method), **SIGNALS), make, method
            )
    return cases


def _trigger(name, *args):
    return lambda: getattr(importlib.import_module("navenv.triggers"), name)(*args)


def _compiled_term(t, y, p):
    return p[0] * y


def _plugin_rule(t, gap, since, lap, p):
    return gap - p[0]


_TRIGGERS = {
    "Trigger": _trigger("Trigger"),
    "Never": _trigger("Never"),
    "Periodic": _trigger("Periodic", 0.5),
    "Event": _trigger("Event", 0.4),
    "DecayingEvent": _trigger("DecayingEvent", 0.1, 0.5, 0.5),
    "StateEvent": _trigger("StateEvent", 0.1, 0.2),
    "Centralized": _trigger("Centralized", 0.2),
    "Combined": _trigger("Combined", 0.1, 0.5, 0.5, 0.2),
    "Dynamic": _trigger("Dynamic", 0.03, 0.5, 1.0, 2.0, 0.5, 0.1),
    "Plugin": _trigger("Plugin", _plugin_rule, (0.1,)),
    "Resend": _trigger("Resend", 0.1, 0.2),
}

#: Cases the walk does not find by itself (objects returned by public functions).
EXTRA = {
    "navenv.triggers.sampled(...).phi": lambda: _call(
        _obj("navenv.triggers.sampled")(_obj("navenv.triggers.Event")(0.4), 0.01).phi, **SIGNALS
    ),
    "navenv.triggers.sampled(...).fires": lambda: _call(
        _obj("navenv.triggers.sampled")(_obj("navenv.triggers.Event")(0.4), 0.01).fires,
        **SIGNALS,
    ),
    "train.vecenv.NCSVecEnv(core=...)": lambda: _call(
        _obj("train.vecenv.NCSVecEnv"),
        core=_obj("navenv.env_core.NCSCore")(1, max_cycles=2),
    ),
    # The base rule's phi has no **kwargs (so the walk does not list it): checked all the same.
    "navenv.triggers.Trigger.phi": lambda: _call(_trigger("Trigger")().phi, **SIGNALS),
    "navenv.triggers.Never.phi": lambda: _call(_trigger("Never")().phi, **SIGNALS),
}

#: Callables the walk finds but this test cannot call, with the reason. Keep it short.
SKIP: dict[str, str] = {}

#: Callables that once accepted an unknown keyword silently, now fixed: ``test_known_offenders``
#: checks each again, so a regression fails with its description.
KNOWN_OFFENDERS = {
    f"navenv.triggers.{cls}.{method}": (
        "navenv/triggers.py: the subclasses' phi(self, *, ..., **_) swallow unknown keyword "
        "signals (Periodic.phi, Event.phi, DecayingEvent.phi, StateEvent.phi, Centralized.phi), "
        "and Trigger.fires(**signals) forwards to them"
    )
    for cls in ("Periodic", "Event", "DecayingEvent", "StateEvent", "Centralized")
    for method in ("phi", "fires")
} | {
    f"navenv.triggers.sampled(...).{method}": "navenv/triggers.py: _Sampled.phi forwards "
    "**signals to the inner trigger's phi, which swallows unknown keywords"
    for method in ("phi", "fires")
}


# ---------------------------------------------------------------------------------------------
# The check
# ---------------------------------------------------------------------------------------------
def offence(key: str, factory) -> str | None:
    """None when ``bogus_kwarg=1`` is rejected as required, else what went wrong."""
    try:
        target, args, kwargs = factory()
    except pytest.skip.Exception:
        return None
    except Exception as exc:  # the table's arguments must be valid
        return f"{key}: building the valid arguments failed: {exc!r}"
    strict = _takes_var_keyword(target)
    try:
        target(*args, **kwargs, **{BOGUS: 1})
    except TypeError as exc:
        if strict and BOGUS not in str(exc):
            return f"{key}: TypeError does not name {BOGUS!r}: {exc}"
        return None
    except Exception as exc:
        return f"{key}: raised {type(exc).__name__} (not a TypeError): {exc}"
    return f"{key}: accepted {BOGUS}=1 silently"


def test_every_public_callable_has_a_case():
    found = set(discover())
    cases = set(_cases())
    missing = sorted(found - cases - set(SKIP))
    stale = sorted((cases | set(SKIP)) - found)
    assert not missing, f"public callables without a case in the table: {missing}"
    assert not stale, f"table entries for callables that are no longer public: {stale}"
    assert len(SKIP) <= 3, f"the skip list must stay short, got {sorted(SKIP)}"


def test_no_public_callable_accepts_unknown_keywords(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # any file a misbehaving callable writes lands here
    cases = {**_cases(), **EXTRA}
    offenders = [
        msg for key, factory in sorted(cases.items())
        if key not in KNOWN_OFFENDERS and (msg := offence(key, factory))
    ]  # fmt: skip
    assert not offenders, "callables that do not reject an unknown keyword:\n" + "\n".join(
        offenders
    )
    assert not list(tmp_path.iterdir()), "a rejected call wrote files"


def test_known_offenders():
    cases = {**_cases(), **EXTRA}
    offenders = [msg for key in sorted(KNOWN_OFFENDERS) if (msg := offence(key, cases[key]))]
    assert not offenders, "\n".join(offenders)


def test_the_check_catches_a_silent_callable():
    # The detector itself: a function with **kwargs that ignores them is reported, one that
    # names the key is not, a plain signature is not.
    def silent(**kwargs):
        return kwargs

    def loud(**kwargs):
        if kwargs:
            raise TypeError(f"unknown keyword(s) {sorted(kwargs)}")

    def vague(**kwargs):
        raise TypeError("bad keyword")

    def plain(x):
        return x

    assert "silently" in offence("silent", lambda: _call(silent))
    assert offence("loud", lambda: _call(loud)) is None
    assert "does not name" in offence("vague", lambda: _call(vague))
    assert offence("plain", lambda: _call(plain, 1)) is None
