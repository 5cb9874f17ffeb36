"""``navenv.uncertainty.Compiled``: a user's uncertainty term compiled as a C callback and
called by the compiled integrator through its address (no plain-Python build)."""

from __future__ import annotations

import pickle

import numba
import numpy as np
import pytest

import navenv
from navenv import triggers as T
from navenv import uncertainty as U
from navenv.errors import UncertaintyError
from navenv.plugin_builtins import paper_ii_term
from fresh_process import step_there_and_here
from navenv.scenarios import paper

X0 = np.array([0.8, -1.2, 0.3, 1.5])


@numba.njit
def scaled_bias(t, y, p):
    return np.full((y.shape[0], 1), p[0]) + p[1] * y


def _zero(t, y):
    return np.zeros((4, 1))


def test_a_compiled_term_agrees_with_the_built_in_one():
    builtin = navenv.simulate(paper("paper_II"), T.Event(0.1), X0, 3.0)
    mine = navenv.simulate(paper(paper_ii_term()), T.Event(0.1), X0, 3.0)
    assert len(builtin.broadcasts) > 10
    assert mine.broadcasts == builtin.broadcasts
    np.testing.assert_array_equal(mine.real.y, builtin.real.y)
    # It can fail: another term gives another real plant.
    other = navenv.simulate(paper(U.Compiled(scaled_bias, (0.1, 0.0))), T.Event(0.1), X0, 3.0)
    assert np.max(np.abs(other.real.y - builtin.real.y)) > 1e-3


def test_a_compiled_term_sums_with_built_in_terms_and_draws_its_parameters():
    unc = U.Compiled(scaled_bias, (U.Uniform(-0.2, 0.2), 0.5)) + U.PaperII()
    net = paper(unc)
    draws = [net.sample_uncertainty(np.random.default_rng(s)) for s in (0, 0, 1)]
    np.testing.assert_array_equal(draws[0], draws[1])
    assert draws[0][0] != draws[2][0] and draws[0][1] == 0.5
    assert net.uncertainty.is_random
    traj = navenv.simulate(net, T.Event(0.1), X0, 2.0)
    assert np.all(np.isfinite(traj.real.y))
    # The env: the same seed, the same episode; a compiled term in its batched core.
    env = navenv.parallel_env(network=net, max_cycles=30)
    runs = []
    for _ in range(2):
        env.reset(seed=3)
        out = [env.step({a: 1 for a in env.agents})[0] for _ in range(5)]
        runs.append(np.concatenate([o[a] for o in out for a in sorted(o)]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_plain_build_calls_the_terms_python_form():
    # A Callback in the network runs the plain-Python build of the integrator.
    plain = paper(U.Callback(_zero) + paper_ii_term())
    a = navenv.simulate(plain, T.Event(0.1), X0, 0.3)
    b = navenv.simulate(paper(paper_ii_term()), T.Event(0.1), X0, 0.3)
    np.testing.assert_allclose(a.real.y, b.real.y, rtol=0, atol=1e-12)


def test_a_network_with_a_compiled_term_pickles():
    net = paper(paper_ii_term())
    net.packed  # noqa: B018 (packed before pickling: its table holds no address)
    again = pickle.loads(pickle.dumps(net))
    a = navenv.simulate(again, T.Event(0.1), X0, 1.0)
    b = navenv.simulate(net, T.Event(0.1), X0, 1.0)
    assert a.broadcasts == b.broadcasts


def test_a_pickled_env_with_a_compiled_term_runs_in_another_process(tmp_path):
    # The callback's address is this process's: the state never holds it, and a fresh process
    # compiles its own (a pickle holding the address would crash there).
    env = navenv.parallel_env(network=paper(paper_ii_term()), max_cycles=30)
    env.reset(seed=1)
    env.step({a: 1 for a in env.agents})
    there, here = step_there_and_here(env, 1, tmp_path)
    assert there == here


def test_bad_terms_are_named():
    with pytest.raises(UncertaintyError, match=r"finite \(4, 1\)"):
        paper(U.Compiled(numba.njit(lambda t, y, p: np.zeros((4, 2)))))
    with pytest.raises(UncertaintyError, match="failed"):
        paper(U.Compiled(numba.njit(lambda t, y, p: y.no_such_attribute)))
    with pytest.raises(navenv.errors.ArgumentTypeError, match="fn"):
        U.Compiled(0.3)
    with pytest.raises(navenv.errors.ArgumentTypeError, match="params"):
        U.Compiled(scaled_bias, 0.3)
