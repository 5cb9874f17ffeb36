"""``navenv.env_core.env_settings``: the one place where the tools turn flat settings into the
env core's keywords; ``train.evaluate``'s flags and ``train.ppo``'s PPOConfig give the same."""

from __future__ import annotations

import pytest

from navenv.env_core import NCSCore, env_settings
from navenv.errors import InvalidArgumentError
from train.evaluate import build_parser, env_kwargs_from_args
from train.ppo_config import PPOConfig, env_kwargs


def test_pieces_go_to_the_scenario_and_nones_to_the_defaults():
    kw = env_settings("consensus", num_agents=6, graph=None, comm_cost=None, horizon=4.0,
                      scenario_kwargs={"graph": "ring"})  # fmt: skip
    assert kw == {"scenario": "consensus", "horizon": 4.0,
                  "scenario_kwargs": {"graph": "ring", "num_agents": 6}}  # fmt: skip
    assert NCSCore(1, **kw).N == 6
    assert env_settings(None, num_agents=3, graph="line") == {"num_agents": 3, "graph": "line"}
    assert env_settings() == {"scenario": "paper"}


def test_errors_name_the_setting_as_the_caller_spells_it():
    with pytest.raises(InvalidArgumentError, match=r"num_agents does not apply.*scenario='"):
        env_settings("paper", num_agents=6)
    with pytest.raises(InvalidArgumentError, match=r"--num-agents does not apply.*--scenario "):
        env_settings("paper", names={"scenario": "--scenario", "num_agents": "--num-agents"},
                     num_agents=6)  # fmt: skip
    with pytest.raises(InvalidArgumentError, match=r"unknown 'nope'.*--plugin"):
        env_settings("nope")


def test_the_cli_and_the_trainer_resolve_alike():
    args = build_parser().parse_args(["event:0.2", "--scenario", "consensus", "--num-agents",
                                      "5", "--comm-cost", "0.25", "--decision-period", "0.1"])
    cfg = PPOConfig(scenario="consensus", num_agents=5, comm_cost=0.25, decision_period=0.1)
    from_cli = env_kwargs_from_args(args)
    from_cfg = env_kwargs(cfg)
    assert from_cfg.pop("action_mode") == "threshold"
    assert from_cli == from_cfg
