"""``render(mode)``: RLlib's PettingZoo wrappers pass a mode; render() stays PettingZoo's.

RLlib 2.61's ``ParallelPettingZooEnv.render`` is ``return self.par_env.render(self.render_mode)``
(``ray/rllib/env/wrappers/pettingzoo_env.py``), where ``render_mode`` is the wrapper's own
attribute (``gymnasium.Env.render_mode``, None unless set).
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from navenv import ncs_v0
from navenv.errors import ArgumentTypeError, InvalidArgumentError


class _RLlibLikeWrapper(gymnasium.Env):
    """What RLlib's ParallelPettingZooEnv does on render (the wrapper's own render_mode)."""

    def __init__(self, env, render_mode=None):
        self.par_env = env
        self.render_mode = render_mode

    def render(self):
        return self.par_env.render(self.render_mode)


def _stepped(render_mode):
    env = ncs_v0.parallel_env(render_mode=render_mode, max_cycles=4)
    env.reset(seed=0)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    return env


@pytest.mark.parametrize("render_mode", ["rgb_array", "ansi"])
def test_render_with_none_or_own_mode_equals_render(render_mode):
    env = _stepped(render_mode)
    plain = env.render()
    outs = [env.render(None), env.render(render_mode), env.render(mode=render_mode)]
    outs += [_RLlibLikeWrapper(env).render(), _RLlibLikeWrapper(env, render_mode).render()]
    for out in outs:
        if render_mode == "rgb_array":
            assert isinstance(out, np.ndarray) and out.shape == plain.shape
            np.testing.assert_array_equal(out, plain)
        else:
            assert out == plain and out.startswith("t=")


def test_render_without_render_mode_warns_and_returns_none():
    env = _stepped(None)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render(None) is None


@pytest.mark.parametrize("bad", ["rgb", "RGB_ARRAY", ""])
def test_render_unknown_mode_is_a_clear_error(bad):
    env = _stepped("rgb_array")
    with pytest.raises(InvalidArgumentError, match=r"unknown mode .*valid are None"):
        env.render(bad)


def test_render_other_valid_mode_names_the_fixed_render_mode():
    env = _stepped("ansi")
    with pytest.raises(InvalidArgumentError, match=r"render_mode='ansi'.*fixed when the env"):
        env.render("rgb_array")
    with pytest.raises(InvalidArgumentError, match="render_mode=None"):
        _stepped(None).render("ansi")


def test_render_mode_of_wrong_type():
    with pytest.raises(ArgumentTypeError, match="expected None or one of"):
        _stepped("ansi").render(3)


def test_gym_view_forwards_the_mode():
    env = ncs_v0.gym_env(render_mode="ansi", max_cycles=3)
    env.reset(seed=1)
    assert env.render("ansi") == env.render()
    with pytest.raises(InvalidArgumentError):
        env.render("human")


def test_rllib_parallel_pettingzoo_env_render():
    pytest.importorskip("tree")  # RLlib's own dependencies (ray[rllib]), not ray[tune]'s
    wrappers = pytest.importorskip("ray.rllib.env.wrappers.pettingzoo_env")
    env = ncs_v0.parallel_env(render_mode="ansi", max_cycles=3)
    wrapped = wrappers.ParallelPettingZooEnv(env)
    wrapped.reset(seed=0)
    assert wrapped.render().startswith("t=")
