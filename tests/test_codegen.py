"""The generated steps (navenv._codegen) compute exactly what the generic kernel does.

Every case runs twice, with the fast path forced on and off (``NAVENV_SPECIALISE``), and
requires the same trajectories, broadcasts and deliveries bit for bit: the located event
instants and the channel's arrivals go through the generated step too. The single-copy step
runs through ``simulate``; the batched one through ``simulator.advance`` on a batch of copies
wider than one block (serial and threaded). A mutation test shows that a generated step one
ulp away in one coefficient is caught, for both.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

import navenv
from navenv import _codegen
from navenv import triggers as T
from navenv import uncertainty as U
from navenv.algorithms import LinearAlgorithm
from navenv.graph import Graph
from navenv.model import AgentModel
from navenv.simulator import advance, attach_channel, initial_state, set_trigger

GRAPH = Graph.from_edges([(0, 1), (1, 2), (2, 3), (3, 0)], 4, weights=[0.5, 1.5, 2.0, 1.0])


def _general_network(n=3, m=2, p=2, graph=GRAPH, omega=(10.0, 20.0, 30.0, 40.0), seed=1,
                     model_seed=0, name="general") -> navenv.Network:
    # A random linear algorithm on ``graph`` and three kinds of uncertainty term.
    rng = np.random.default_rng(seed)
    N = graph.num_nodes
    alg = LinearAlgorithm(
        p=p, Fn=rng.normal(size=(N, n, m)), f0=rng.normal(size=(N, n)),
        Hy=rng.normal(size=(m, m)), Ho=rng.normal(size=(m, m)), Hn=rng.normal(size=(m, m)),
        Hz=rng.normal(size=(m, p)), h0=rng.normal(size=m), Gz=-np.eye(p),
        Gy=rng.normal(size=(p, m)), Go=rng.normal(size=(p, m)), Gn=rng.normal(size=(p, m)),
        g0=rng.normal(size=p),
    )  # fmt: skip
    unc = U.Sinusoid(0.3, 2.0, 0.1) + U.Linear(0.05) + U.Coupling(0.1, "tanh", relative=True)
    return navenv.Network(models=AgentModel.random(n, m, seed=model_seed), graph=graph,
                          algorithm=alg, uncertainty=unc, omega=list(omega), name=name)


def _run(monkeypatch, mode: str, net, trigger, x0, t_final, channel=None):
    monkeypatch.setenv("NAVENV_SPECIALISE", mode)
    return navenv.simulate(net, trigger, x0, t_final, channel=channel, seed=3)


def _same(a, b) -> None:
    for layer in ("ideal", "navigator", "real"):
        np.testing.assert_array_equal(getattr(a, layer).x, getattr(b, layer).x, err_msg=layer)
    for key in a.dob:
        np.testing.assert_array_equal(a.dob[key], b.dob[key], err_msg=key)
    assert a.broadcasts == b.broadcasts
    assert len(a.deliveries) == len(b.deliveries)
    for da, db in zip(a.deliveries, b.deliveries, strict=True):
        assert da[:4] == db[:4]
        np.testing.assert_array_equal(da[4], db[4])


PAPER_CASES = [
    ("quadratic", T.Event(0.4), None),
    ("paper_I", T.Event(0.2), None),
    ("paper_II", T.Periodic(0.5), None),
    ("zero", T.Centralized(0.2), None),
    ("quadratic", T.Event(0.4, eps_low=0.2), "delay:0.03+bernoulli:0.2"),
    ("quadratic", T.Never(), None),
]


@pytest.mark.parametrize(("unc", "trigger", "channel"), PAPER_CASES)
def test_generated_step_is_bit_identical_on_the_paper_scenario(monkeypatch, x0_paper, unc,
                                                               trigger, channel):
    net = navenv.scenarios.paper(unc)
    assert _codegen.step_function(net, force=True) is not None
    fast = _run(monkeypatch, "1", net, trigger, x0_paper, 3.0, channel)
    slow = _run(monkeypatch, "0", net, trigger, x0_paper, 3.0, channel)
    assert len(fast.broadcasts) > 4 or isinstance(trigger, T.Never)
    _same(fast, slow)


def _batch_run(monkeypatch, mode: str, net, trigger, B: int, nsub: int, channel=None,
               threads: int = 1) -> list:
    # B copies from different states and uncertainty draws, recorded (serial) or threaded.
    monkeypatch.setenv("NAVENV_SPECIALISE", mode)
    N = net.N
    rng = np.random.default_rng(7)
    x0 = rng.uniform(-5, 5, (B, N, net.n))
    unc = np.stack([net.sample_uncertainty(np.random.default_rng(b)) for b in range(B)])
    st = initial_state(net, x0, unc, trigger.params(N).size)
    set_trigger(st, trigger, N)
    st.kstep[:] = np.arange(B) % 13  # copies at different times, as after the vector env's resets
    if channel is not None:
        attach_channel(st, net, navenv.channels.make_channel(channel), 1e-3, np.arange(B) + 1)
    advance(net, st, 0, 1e-3, trigger, force=np.ones((N, B), dtype=np.bool_))
    serial = threads == 1
    c, rec, ev = advance(net, st, nsub, 1e-3, trigger, record=serial,
                         events_capacity=4000 if serial else 0, threads=threads)  # fmt: skip
    assert st._args[net][1][1] == (2 if mode == "1" else 0)  # the batched step, or not
    return [st.X, st.H, st.kstep, c.bcount, c.acc, c.acc_agent, rec, ev]


# The batched step emits each uncertainty term with the code the single-copy step uses (the
# kernel's own ``uncertainty``, inlined), which the cases above check term by term; so the
# batched cases keep every trigger and the channel on the one network the warm-up already
# compiled, instead of paying a cold compile of some 15 s per other uncertainty. The general
# network below checks the batched step on other terms.
BATCHED_CASES = [("quadratic", trigger, channel) for _, trigger, channel in PAPER_CASES]


@pytest.mark.parametrize(("unc", "trigger", "channel"), BATCHED_CASES)
def test_batched_step_is_bit_identical_on_the_paper_scenario(monkeypatch, unc, trigger,
                                                             channel):
    net = navenv.scenarios.paper(unc)
    assert _codegen.step_function(net, force=True, batched=True) is not None
    # 67 copies: a full block of _kernel.BLOCK and a partial one; threaded, 131 copies: a full
    # and a partial block per thread.
    for threads, B in ((1, 67), (2, 131)):
        fast = _batch_run(monkeypatch, "1", net, trigger, B, 600, channel, threads)
        slow = _batch_run(monkeypatch, "0", net, trigger, B, 600, channel, threads)
        assert fast[3].sum() > B or isinstance(trigger, T.Never)
        for a, b in zip(fast, slow, strict=True):
            np.testing.assert_array_equal(a, b)


def test_generated_step_is_bit_identical_on_a_general_network(monkeypatch):
    net = _general_network()
    x0 = np.random.default_rng(5).normal(size=(4, 3))
    fast = _run(monkeypatch, "1", net, T.Event(0.05), x0, 1.0)
    slow = _run(monkeypatch, "0", net, T.Event(0.05), x0, 1.0)
    assert len(fast.broadcasts) > 8
    _same(fast, slow)


def test_batched_step_is_bit_identical_on_a_general_network(monkeypatch):
    # n = 2, m = 2, p = 1 on two agents: every kind of row within the batched step's size limit.
    net = _general_network(n=2, m=2, p=1, graph=Graph.from_edges([(0, 1)], 2, weights=[0.7]),
                           omega=(10.0, 25.0), seed=2, model_seed=3, name="small")
    assert _codegen.step_function(net, force=True, batched=True) is not None
    fast = _batch_run(monkeypatch, "1", net, T.Event(0.05), 70, 200)
    slow = _batch_run(monkeypatch, "0", net, T.Event(0.05), 70, 200)
    assert fast[3].sum() > 70 * 2
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(a, b)


def test_env_single_copy_is_unchanged_by_the_generated_step(monkeypatch):
    def episode(mode):
        monkeypatch.setenv("NAVENV_SPECIALISE", mode)
        env = navenv.parallel_env(max_cycles=40)
        obs, _ = env.reset(seed=11)
        out = [obs]
        rng = np.random.default_rng(0)
        while env.agents:
            act = {a: rng.uniform(-1, 1, size=1).astype(np.float32) for a in env.agents}
            obs, rew, *_ = env.step(act)
            out.append((obs, rew))
        return out

    _codegen.step_function(navenv.scenarios.paper(), force=True)
    fast, slow = episode("1"), episode("0")
    assert repr(fast) == repr(slow)


def test_a_one_ulp_change_in_the_generated_step_is_detected(monkeypatch, x0_paper):
    # The bit-equality tests above can fail: nudge one coefficient of the generated source.
    net = navenv.scenarios.paper("quadratic")
    original = _codegen._lit

    def nudged(v):
        v = float(v)
        return repr(np.nextafter(v, np.inf)) if v == 30.0 else original(v)

    monkeypatch.setattr(_codegen, "_lit", nudged)
    mutated = navenv.scenarios.paper("quadratic")  # a fresh object: its own generated source
    assert _codegen.step_function(mutated, force=True) is not None
    monkeypatch.setattr(_codegen, "_lit", original)
    a = _run(monkeypatch, "1", mutated, T.Event(0.4), x0_paper, 1.0)
    b = _run(monkeypatch, "0", net, T.Event(0.4), x0_paper, 1.0)
    assert not np.array_equal(a.real.x, b.real.x)
    monkeypatch.setattr(_codegen, "_lit", nudged)
    monkeypatch.setenv("NAVENV_SPECIALISE", "auto")
    assert _codegen.step_function(mutated, force=True, batched=True) is not None
    monkeypatch.setattr(_codegen, "_lit", original)
    a = _batch_run(monkeypatch, "1", mutated, T.Never(), 3, 100)
    b = _batch_run(monkeypatch, "0", net, T.Never(), 3, 100)
    assert not np.array_equal(a[0], b[0])


def test_an_empty_batch_runs_without_a_generated_step(monkeypatch):
    # B = 0 is neither one copy nor a batch: no step is asked for (it once took the one-copy
    # step's address for the batched one).
    net = navenv.scenarios.paper()
    _codegen.step_function(net, force=True)
    monkeypatch.setenv("NAVENV_SPECIALISE", "1")
    st = initial_state(net, np.zeros((0, 4, 1)), np.zeros((0, net.packed.n_unc_params)), 0)
    set_trigger(st, T.Never(), 4)
    c, _, _ = advance(net, st, 10, 1e-3, T.Never())
    assert st.X.shape == (24, 0) and c.bcount.shape == (4, 0)
    assert st._args[net][1] == (0, 0)


def test_fast_path_is_off_for_large_networks_and_on_request(monkeypatch):
    big = navenv.scenarios.consensus(_codegen.MAX_ROWS // 6 + 1)
    assert _codegen.step_function(big, force=True) is None
    wide = navenv.scenarios.consensus(_codegen.MAX_BATCH_ROWS // 6 + 1)
    assert _codegen.step_function(wide, force=True, batched=True) is None
    monkeypatch.setenv("NAVENV_SPECIALISE", "0")
    assert _codegen.step_function(navenv.scenarios.paper(), force=True) is None


def test_compiling_waits_until_it_pays(monkeypatch, tmp_path):
    monkeypatch.setenv("NAVENV_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(_codegen, "_loaded", {})
    monkeypatch.setattr(_codegen, "_usage", {})
    net = navenv.scenarios.paper(U.Bias(0.125))
    assert _codegen.step_function(net, 10) is None
    assert not list(tmp_path.rglob("step_*.py"))
    # Steps left by another kernel source, with numba's cache of them: a new compile prunes
    # the one unused for a while and keeps the recent one (another version in use).
    steps = tmp_path / "steps"
    (steps / "__pycache__").mkdir(parents=True)
    old = time.time() - _codegen.PRUNE_AFTER_S - 60
    for stem in ("step_0ld", "step_recent"):
        for name in (f"{stem}.py", f"{stem}.ok", f"__pycache__/{stem}.step-1.py311.nbi"):
            (steps / name).write_text("# Generated\n# kernel source sha256 0123\n")
            if stem == "step_0ld":
                os.utime(steps / name, (old, old))
    (steps / "step_garbled.py").write_bytes(b"\xff\xfe\n\xff\n")  # unreadable: left alone
    fn = _codegen.step_function(net, _codegen.AMORTISE_SUBSTEPS)
    assert fn is not None
    assert not list(steps.rglob("step_0ld*"))
    assert len(list(steps.rglob("step_recent*"))) == 3
    assert len(list(steps.glob("step_*.ok"))) == 2
    assert _codegen.step_function(net, 0) is fn
    # The batched step counts copy-substeps, separately.
    assert _codegen.step_function(net, _codegen.AMORTISE_SUBSTEPS, batched=True) is None
    many = _codegen.step_function(net, _codegen.AMORTISE_COPY_SUBSTEPS, batched=True)
    assert many is not None and many is not fn
    # A new process finds the compiled step on disk and takes it at once.
    code = (
        "import navenv; from navenv import _codegen, uncertainty as U; "
        "net = navenv.scenarios.paper(U.Bias(0.125)); "
        "print(_codegen.step_function(net, 0) is not None)"
    )
    env = {"NAVENV_CACHE_DIR": str(tmp_path), "PATH": ""}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300, check=True)  # fmt: skip
    assert out.stdout.strip() == "True"


def test_a_step_that_cannot_be_built_warns_once_and_falls_back(monkeypatch, tmp_path, x0_paper):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("NAVENV_CACHE_DIR", str(blocker))  # steps/ cannot be made under a file
    monkeypatch.setattr(_codegen, "_cache_dirs", lambda: [blocker / "steps", blocker / "tmp"])
    monkeypatch.setattr(_codegen, "_loaded", {})
    monkeypatch.setattr(_codegen, "_failed", set())
    net = navenv.scenarios.paper(U.Bias(0.25))
    with pytest.warns(RuntimeWarning, match="generated step could not be built"):
        assert _codegen.step_function(net, force=True) is None
    assert _codegen.step_function(net, force=True) is None  # remembered: no second warning
    monkeypatch.setenv("NAVENV_SPECIALISE", "1")
    traj = navenv.simulate(net, T.Event(0.4), x0_paper, 0.5)
    assert len(traj.broadcasts) >= 4


def test_numba_disable_jit_runs_the_plain_build():
    code = (
        "import numpy as np, navenv; from navenv import triggers as T, _build; "
        "assert _build.compiled._PURE; "
        "tr = navenv.simulate(navenv.scenarios.paper(), T.Event(0.4), np.ones(4), 0.02); "
        "print(len(tr.t))"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300, check=True)  # fmt: skip
    assert out.stdout.strip() == "21"
