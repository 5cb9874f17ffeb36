"""The README's first command, ``python -m train``, end to end on a tiny budget, with each
trainer."""

from __future__ import annotations

import json

import pytest

TINY = {
    "es": ["--generations", "2", "--population", "4", "--es-episodes", "2", "--eval-every", "1",
           "--eval-episodes", "2"],
    "ppo": ["--trainer", "ppo", "--timesteps", "2048"],
}  # fmt: skip


@pytest.mark.parametrize("trainer", list(TINY))
def test_main_job_trains_evaluates_and_writes_its_files(tmp_path, trainer):
    from train.main import main

    out = tmp_path / "main"
    # ES asks for the search at its own rate; PPO leaves it to the default, which skips it
    # with fewer than 50 held-out episodes.
    target = ["--target-episodes", "2"] if trainer == "es" else []
    main([*TINY[trainer], "--episodes", "2", *target, "--out", str(out)])
    for name in ("pareto.png", "episode.png", "evaluation.json", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trainer"] == trainer and summary["agent_steps"] >= 2048
    assert "learned" in summary
    d = summary["learned"]["envelope_difference"]  # against the tuned front
    assert {"envelope_error", "broadcast_rate", "relative"} <= set(d) or "reason" in d
    assert [row["rate"] for row in summary["table"]] == [0.8, 1.2, 2.0, 5.0]
    b = summary["best_analytic_return"]  # paired against the best analytic point's return
    assert not b["policy"].startswith(("torch:", "sb3:")) and len(b["difference"]["ci95"]) == 2
    assert ("at_own_rate" in summary) is (trainer == "es")
    if trainer == "es":
        # Its base is the front's best threshold rule on *training* episodes.
        assert summary["base"] and not summary["base"].endswith("@threshold")
    # Its episode figure runs on the batched core: the PettingZoo env's episode of the learned
    # policy, bit for bit (the MLP sees two rows instead of one).
    from agents.spec import make_policy
    from navenv import ncs_v0, parallel_env

    learned = f"torch:{out / 'es'}" if trainer == "es" else f"sb3:{out / 'ppo' / 'model.zip'}"
    kwargs = {"observe_age": True} if trainer == "es" else {}
    env, policy = parallel_env(render_mode="rgb_array", **kwargs), make_policy(learned)
    obs, _ = env.reset(seed=10**6)
    policy.bind(env)
    policy.reset(seed=10**6)
    while env.agents:
        obs, *_ = env.step(policy.act_dict(obs, env))
    want, got = env.trajectory(), ncs_v0.episode_on_core(make_policy(learned), 10**6, **kwargs)
    assert got.broadcasts == want.broadcasts and len(got.broadcasts) > 4
    assert (got.navigator.y == want.navigator.y).all() and (got.real.y == want.real.y).all()


@pytest.mark.parametrize(("flags", "named"), [(["--timesteps", "20000"], "--timesteps"),
                                              (["--trainer", "ppo", "--es-episodes", "4"],
                                               "--es-episodes")])  # fmt: skip
def test_a_flag_of_the_other_trainer_is_refused_not_ignored(flags, named, capsys):
    # `python -m train --timesteps N` once trained ES for its 40 generations, ignoring N.
    from train.main import main

    with pytest.raises(SystemExit):
        main([*flags, "--out", "/nonexistent/never-written"])
    err = capsys.readouterr().err
    assert named in err and "--trainer" in err
