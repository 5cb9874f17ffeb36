"""Plug-ins (``navenv.plugins``): a module that registers a scenario and a policy loader reaches
the CLIs through ``--plugin`` and subprocesses through ``NAVENV_PLUGINS``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from navenv import plugins
from navenv.errors import InvalidArgumentError

PLUGIN = '''
import numpy as np
import navenv
from agents.base import Policy
from agents.spec import register_policy_loader


def short_line(num_agents=3):
    return navenv.scenarios.consensus(num_agents=num_agents, graph="line")


class Every(Policy):
    family = "every"
    params = ()
    modes = ("broadcast",)
    preferred_mode = "broadcast"

    def _act(self, obs, state):
        return np.ones(obs.shape[:2], dtype=np.int64)


navenv.scenarios.register_scenario("plugin_short_line", short_line, overwrite=True)
register_policy_loader("every", lambda path: Every(), "anything", overwrite=True)
'''


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    (tmp_path / "navenv_test_plugin.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(tmp_path))
    # Recorded, so the variable and the list of loaded plug-ins are put back afterwards: other
    # tests of this worker (and their subprocesses) must not inherit the test plug-in.
    monkeypatch.setenv(plugins.ENV_VAR, "")
    monkeypatch.setattr(plugins, "_loaded", [])
    return tmp_path


def _run(args, plugin_dir, env_extra=None):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.getcwd()])}
    env.pop(plugins.ENV_VAR, None)
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "train.evaluate", *args], capture_output=True,
                          text=True, timeout=600, env=env)  # fmt: skip


def test_cli_knows_a_plugin_scenario_and_loader_only_with_the_plugin(plugin_dir, tmp_path):
    args = ["every:x", "--scenario", "plugin_short_line", "--num-agents", "3", "--episodes", "2",
            "--horizon", "1", "--no-progress"]  # fmt: skip
    without = _run(args, plugin_dir)
    assert without.returncode == 2 and "--plugin MODULE" in without.stderr
    out = tmp_path / "r.json"
    ok = _run([*args, "--plugin", "navenv_test_plugin", "--json", str(out)], plugin_dir)
    assert ok.returncode == 0, ok.stderr[-2000:]
    res = json.loads(out.read_text())["every:x"]
    assert res["action_mode"] == "broadcast" and res["broadcast_rate"] > 0
    # Through the environment variable instead (how worker processes inherit them).
    env_ok = _run(args, plugin_dir, {plugins.ENV_VAR: "navenv_test_plugin"})
    assert env_ok.returncode == 0, env_ok.stderr[-2000:]


def test_load_plugins_sets_the_variable_and_names_a_missing_module(plugin_dir):
    loaded = plugins.load_plugins(["navenv_test_plugin"], entry_points=False)
    assert "navenv_test_plugin" in loaded
    assert os.environ[plugins.ENV_VAR] == "navenv_test_plugin"
    import navenv

    assert "plugin_short_line" in navenv.scenarios.scenario_names()
    with pytest.raises(InvalidArgumentError, match=r"no_such_navenv_plugin.*importable"):
        plugins.load_plugins(["no_such_navenv_plugin"], entry_points=False)
