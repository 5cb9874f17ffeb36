"""train.tune, train.search and train.front: a deterministic search on training seeds only, a
front never above the old one-parameter slices, and front files refused when stale."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from train import front as F
from train import tune as TU
from train.evaluate import EVAL_SEED, TRAIN_SEED_LIMIT, evaluate
from train.families import FAMILIES, BatchEvaluator, Space, bound_hits, policy_name
from train.search import Point, Race, RateBins, SearchResult, front, interpolate, thin

# Short episodes: the tests check the machinery, not the numbers.
FAST = {"scenario": "paper", "horizon": 2.0}
SPACES = ["event@native", "decaying@threshold"]


@pytest.fixture(scope="module")
def tiny_tune():
    return TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=0.7, degree_rate=None,
                   validation_episodes=4, threads=1, progress=None)  # fmt: skip


def _key(points):
    return [(p.label, np.round(p.params, 15).tolist(), p.rate, p.error) for p in points]


def test_same_seed_and_budget_give_the_same_front(tiny_tune):
    again = TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=0.7,
                    degree_rate=None, validation_episodes=4, threads=2, progress=None)
    assert _key(again["front"]) == _key(tiny_tune["front"])  # threads change nothing either
    other = TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=0.7,
                    degree_rate=None, validation_episodes=4, seed=TU.TUNE_SEED + 17, threads=1,
                    progress=None)  # fmt: skip
    assert _key(other["front"]) != _key(tiny_tune["front"])


def test_worker_processes_give_the_serial_front(tiny_tune):
    from train.process_map import ProcessMap

    with ProcessMap(2, cost=TU.job_cost) as mapper:
        pooled = TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=0.7,
                         degree_rate=None, validation_episodes=4, threads=1, progress=None,
                         mapper=mapper)  # fmt: skip
        # The searches, the envelope's spaces going on, the validation.
        assert mapper.calls == 3 and mapper._pool is not None
    assert _key(pooled["front"]) == _key(tiny_tune["front"])
    assert _key(pooled["points"]) == _key(tiny_tune["points"])


def _synthetic(params):
    # A smooth stand-in for the batched evaluator: a lower threshold broadcasts more, and the
    # other parameters move the error; two "episodes".
    thr, other = params[:, 0, 0], params[:, 0, 1:].sum(axis=1)
    rate = 0.2 / thr**0.7
    err = thr * (1.0 + (np.log(other + 1e-3) + 1.0) ** 2)
    return {k: np.stack([v, 1.01 * v], axis=1) for k, v in
            (("broadcast_rate", rate), ("nav_ideal_error_mean", err), ("return_mean", -err))}


def test_a_resumed_search_is_the_uninterrupted_one():
    from train.search import search

    space = Space(FAMILIES["decaying@native"], 4)
    whole = search(space, _synthetic, rounds=6, seed=3)
    part = search(space, _synthetic, rounds=3, seed=3)
    again = search(space, _synthetic, rounds=6, seed=3, resume=part)
    assert len(part.points) < len(whole.points)
    assert _key(again.points) == _key(whole.points) and again.rounds == whole.rounds == 6
    assert [p.round for p in again.points] == [p.round for p in whole.points]
    assert _key(part.points) == _key(whole.points[:len(part.points)])  # part is not changed
    # With a race (children judged on the first "episode" first), which reads every point's
    # numbers on it: the resumed run keeps them.
    race = Race(lambda p: {k: v[:, :1] for k, v in _synthetic(p).items()},
                lambda p: {k: v[:, 1:] for k, v in _synthetic(p).items()}, 1, slack=0.05)
    whole = search(space, _synthetic, rounds=6, seed=4, race=race)
    again = search(space, _synthetic, rounds=6, seed=4, race=race,
                   resume=search(space, _synthetic, rounds=2, seed=4, race=race))
    assert whole.raced_out > 0 and again.raced_out == whole.raced_out
    assert _key(again.points) == _key(whole.points)
    with pytest.raises(ValueError, match="resume"):
        search(space, _synthetic, rounds=6, resume=SearchResult(list(part.points), rounds=3))


def test_the_envelope_spaces_go_on_and_the_doubled_run_nests(tiny_tune):
    info = tiny_tune["info"]
    held = TU.envelope_holders(tiny_tune["points"])
    on = [lab for lab in SPACES if "envelope_rounds" in info[lab]]
    assert on and on == [lab for lab in SPACES if lab in held]
    base = {lab: info[lab]["rounds"] // (TU.ENVELOPE_ROUNDS if lab in on else 1)
            for lab in SPACES}  # fmt: skip
    assert all(info[lab]["rounds"] == TU.ENVELOPE_ROUNDS * base[lab] for lab in on)
    off = TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=0.7, degree_rate=None,
                  validation_episodes=4, threads=1, progress=None, envelope_rounds=1)
    assert [off["info"][lab]["rounds"] for lab in SPACES] == [base[lab] for lab in SPACES]
    doubled = TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=0.7,
                      degree_rate=None, validation_episodes=4, threads=1, progress=None,
                      check_convergence=True, convergence_episodes=6)  # fmt: skip
    # Both fronts are measured on episodes after the validation's, which chose them.
    assert doubled["convergence"]["episodes"] == [TU.TUNE_SEED + 8, TU.TUNE_SEED + 14]
    assert "selection" in doubled["convergence"]
    # The doubled run's first half is the default run, point for point.
    half = [p for p in doubled["points"] if p.round <= info[p.label]["rounds"]]
    assert _key(half) == _key(tiny_tune["points"])
    assert len(doubled["points"]) > len(half)
    with pytest.raises(ValueError, match="--envelope-rounds"):
        TU.tune(FAST, spaces=SPACES, episodes=4, envelope_rounds=0, progress=None)


def test_the_doubling_test_measures_both_fronts_where_neither_was_chosen():
    # Two fronts of the same points, the first's numbers made twice as bad (as a choice among
    # fewer candidates can look on the episodes that made it): on those numbers the second
    # lowers the envelope by half; on fresh episodes, where the points are the same, by 0.
    fam = FAMILIES["decaying@native"]
    params = np.stack([np.tile([c0, 1.0, 0.5], (4, 1)) for c0 in (0.02, 0.05, 0.1, 0.2, 0.4)])
    seeds = range(TU.TUNE_SEED + 900, TU.TUNE_SEED + 906)
    m = BatchEvaluator(FAST, seeds)(fam, params)
    rate, err = m["broadcast_rate"].mean(axis=1), m["nav_ideal_error_mean"].mean(axis=1)
    full = front([Point("decaying@native", None, params[k], float(rate[k]), float(err[k]),
                        math.nan) for k in range(5)])  # fmt: skip
    half = [Point(p.label, None, p.params, p.rate, 2.0 * p.error, math.nan) for p in full]
    c = TU.fresh_convergence(FAST, half, full, seeds, 1, resamples=20)
    inside = [row for row in c["table"] if math.isfinite(row["lowering"])]
    sel = [row["lowering"] for row in c["selection"]["table"] if math.isfinite(row["lowering"])]
    assert inside and sel and min(sel) == pytest.approx(0.5)
    assert all(row["lowering"] == 0.0 and row["ci95"] == [0.0, 0.0] for row in inside)
    assert c["episodes"] == [seeds[0], seeds[-1] + 1] and c["max_lowering"] == 0.0
    # On other episodes the same points have other numbers, and the measure follows them.
    other = TU.fresh_convergence(FAST, half, full, range(TU.TUNE_SEED + 950, TU.TUNE_SEED + 956),
                                 1, resamples=20)  # fmt: skip
    assert [row["full"] for row in other["table"]] != [row["full"] for row in c["table"]]


def _race_job(k: int, slack: float):
    return TU.SpaceJob(FAST, list(range(TU.TUNE_SEED, TU.TUNE_SEED + 8)), 1, "decaying@native",
                       3, 1, 7, progress=False, race_episodes=k, race_slack=slack)


def test_a_child_that_finishes_the_race_has_the_full_evaluation_numbers():
    plain, info = TU.run_space(_race_job(0, 0.15))
    loose, _ = TU.run_space(_race_job(3, math.inf))  # nobody is dropped: the same search
    assert _key(loose.points) == _key(plain.points) and loose.raced_out == 0
    assert info["raced_out"] == 0 and info["points"] == len(plain.points)
    strict, sinfo = TU.run_space(_race_job(3, 0.0))  # only children on the polyline go on
    assert strict.raced_out > 0 and sinfo["raced_out"] == strict.raced_out
    first = [p for p in plain.points if p.round <= 0]
    assert _key([p for p in strict.points if p.round <= 0]) == _key(first)
    ev = BatchEvaluator(FAST, range(TU.TUNE_SEED, TU.TUNE_SEED + 8))
    later = [p for p in strict.points if p.round > 0]
    m = ev(FAMILIES["decaying@native"], np.stack([p.params for p in later]))
    assert [p.error for p in later] == m["nav_ideal_error_mean"].mean(axis=1).tolist()
    assert [p.head_error for p in later] == m["nav_ideal_error_mean"][:, :3].mean(1).tolist()


def test_the_prescreen_drops_only_what_the_screen_drops():
    # An ordinary dynamic point, two chattering ones (threshold near 0: thousands of broadcasts
    # a second) and one between; the stretches' counts bound the screen's rate from below.
    fam = FAMILIES["dynamic@native"]
    scr = BatchEvaluator(FAST, range(TU.TUNE_SEED, TU.TUNE_SEED + TU.SCREEN_EPISODES))
    pre = TU.prescreen_evaluators(scr)
    assert [e.cfg.max_cycles for e in pre] == list(TU.PRESCREEN_CYCLES)
    rows = [[0.01, 0.3, 10, 1, 0.5, 1], [1e-4, 0.0, 1e4, 1e-4, 0.0, 1e-4],
            [1e-4, 0.0, 1e-3, 1e3, 0.0, 1e6], [0.003, 0.0, 1e4, 1e-4, 0.0, 1e-4]]
    params = np.stack([np.tile(np.array(r, dtype=np.float64), (scr.N, 1)) for r in rows])
    full = scr(fam, params)["broadcast_rate"].mean(axis=1)
    for ev in pre:
        floor = ev(fam, params)["broadcast_rate"].mean(axis=1) * ev.cfg.horizon / scr.cfg.horizon
        assert np.all(floor <= full)
    got = TU._screen(scr, fam, pre)(params)
    out = full > TU.SCREEN_RANGE[1]
    assert out[1] and out[2] and not out[0]
    assert np.all(np.isinf(got[out])) and got[~out].tolist() == full[~out].tolist()


def test_a_negative_race_is_refused():
    with pytest.raises(ValueError, match="--race-episodes"):
        TU.tune(FAST, spaces=SPACES, episodes=4, race_episodes=-1, progress=None)


@pytest.mark.parametrize("flag", ["--heldout-episodes", "--episodes"])
def test_an_episode_count_below_one_is_refused_before_the_search(flag, capsys):
    # Found after the search (the held-out evaluation), it used to lose the whole run.
    with pytest.raises(SystemExit):
        TU.main([flag, "0", "--spaces", "event@native"])
    assert f"{flag}: needs 1 or more episodes, got 0" in capsys.readouterr().err


def test_the_longest_search_starts_first():
    shared = TU.SpaceJob(FAST, [0], 1, "dynamic@native", 14, 1, 0)
    degree = TU.SpaceJob(FAST, [0], 1, "combined@native", 18, 1, 0, window=(0.8, 1.8))
    assert TU.job_cost(shared) > TU.job_cost(degree) > TU.job_cost((FAST, [None] * 3, [0], 1))


def test_a_warm_started_front_is_nowhere_above_its_start(tiny_tune):
    # A front of three times the budget; the tiny one alone lies above it somewhere.
    start = TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=2.0,
                    degree_rate=None, validation_episodes=4, threads=1, progress=None)["front"]

    def above(pts):
        return [p.rate for p in start if interpolate(pts, p.rate) > p.error * (1 + 1e-12)]

    assert above(tiny_tune["front"])
    warm = [{"space": p.label, "params": p.params.tolist()} for p in start]
    again = TU.tune(FAST, spaces=SPACES, episodes=4, rounds_per_parameter=0.7,
                    degree_rate=None, validation_episodes=4, threads=1, progress=None,
                    warm_start=warm)  # fmt: skip
    assert above(again["front"]) == []


def test_training_and_heldout_seeds_never_overlap(tiny_tune):
    _, hi = tiny_tune["seeds"]
    assert hi <= TRAIN_SEED_LIMIT <= EVAL_SEED
    with pytest.raises(ValueError, match="training seeds"):
        TU.tune(FAST, spaces=SPACES, episodes=10, seed=TRAIN_SEED_LIMIT - 5, progress=None)
    data = json.loads(F.default_front_path({"scenario": "paper"}).read_text())
    h_lo = data["heldout"]["seed"]
    h_hi = h_lo + data["heldout"]["episodes"]
    assert h_lo >= EVAL_SEED
    for key in ("seeds", "validation_seeds"):
        t_lo, t_hi = data["training"][key]
        assert t_hi <= TRAIN_SEED_LIMIT and (t_hi <= h_lo or h_hi <= t_lo)
    v_lo, _ = data["training"]["validation_seeds"]
    assert v_lo >= data["training"]["seeds"][1]  # the search never saw the validation episodes


def test_tuned_envelope_at_or_below_the_one_parameter_slices(tiny_tune):
    # On the episodes the front is built from (the validation ones): the tuned front, started
    # from the old grids, interpolated at every rate of the slices' range lies at or below the
    # slices' own interpolation.
    ev = BatchEvaluator(FAST, range(*tiny_tune["validation_seeds"]))
    for spec, label in [("event:0.01..2:10", "event@native"),
                        ("decaying:0.01..1:8,1.0,0.5", "decaying@threshold")]:
        fam = FAMILIES[label]
        init = TU._slice_init(label, 4)
        m = ev(fam, Space(fam, 4).decode(init))
        pts = sorted((Point("", u, np.zeros(0), float(r), float(e), 0.0) for u, r, e in zip(
            init, m["broadcast_rate"].mean(1), m["nav_ideal_error_mean"].mean(1),
            strict=True)), key=lambda p: p.rate)  # fmt: skip
        tuned = tiny_tune["front"]
        checked = 0
        for r in np.geomspace(pts[0].rate, pts[-1].rate, 200):
            a, b = interpolate(tuned, float(r)), interpolate(pts, float(r))
            if math.isfinite(a):
                assert a <= b * (1 + 1e-12), (spec, r, a, b)
                checked += 1
        assert checked > 50, spec


def test_front_and_thinning():
    mk = lambda r, e: Point("x", np.zeros(1), np.zeros((1, 1)), r, e, 0.0)  # noqa: E731
    pts = [mk(1.0, 1.0), mk(1.01, 0.99), mk(1.2, 1.1), mk(1.3, 0.8), mk(2.5, 0.5), mk(1.9, 0.6)]
    f = front(pts)
    assert [p.rate for p in f][:4] == [1.0, 1.01, 1.3, 1.9]
    # 1.9 -> 2.5 is a 32 % gap, nothing in between to fill it with
    assert f[-1].rate == 2.5
    t = thin(f)
    assert t[0].rate == 1.0 and t[-1].rate == 2.5 and len(t) <= len(f)
    for r in np.geomspace(1.0, 2.5, 50):
        assert interpolate(t, float(r)) <= interpolate(f, float(r)) + 1e-15  # never raised


def test_every_space_front_point_below_the_fine_rates_is_validated():
    # Where the envelope is steep the search's error of a point is uncertain by some 10 %: a
    # space's front point there is validated even 10 % above the envelope of the search
    # numbers; above FINE_BELOW the 3 % slack still leaves it out.
    from train.search import FINE_BELOW

    def pt(label, rate, error):
        return Point(label, np.zeros(1), np.zeros((4, 1)), rate, error, 0.0, 1)

    low, high = 0.75 * FINE_BELOW, 2.0
    envelope = [pt("a", r, 0.1 / r) for r in (0.4, low, 1.0, high, 4.0)]
    steep, flat = pt("b", low * 1.001, 1.1 * 0.1 / low), pt("b", high * 1.001, 1.1 * 0.1 / high)
    chosen = {id(p) for p in TU._candidates([*envelope, steep, flat])}
    assert id(steep) in chosen and id(flat) not in chosen
    assert {id(p) for p in envelope} <= chosen


def test_the_search_bins_are_finer_where_the_envelope_is_steep():
    # Below FINE_BELOW a bin spans FINE_RATIO, above it BIN_RATIO, and the coarse bins keep the
    # edges they have without the fine ones (so the search above them is unchanged in kind).
    from train import search as S

    bins = RateBins(fine=(S.FINE_BELOW, S.FINE_RATIO))
    ratios = bins.edges[1:] / bins.edges[:-1]
    fine = bins.edges[1:] <= S.FINE_BELOW * (1 + 1e-12)
    np.testing.assert_allclose(ratios[fine], S.FINE_RATIO, rtol=1e-12)
    np.testing.assert_allclose(ratios[~fine], S.BIN_RATIO, rtol=1e-12)
    assert bins.edges[0] <= S._BIN_SPAN[0] and bins.edges[-1] >= S._BIN_SPAN[1]
    assert fine.sum() >= 10 and bins.index(0.5) != bins.index(0.52)
    assert len(bins.best) == len(bins.edges) - 1 and len(RateBins().best) < len(bins.best)
    # Finer bins, fewer children each: about as many children per unit of log-rate as before.
    kids = np.array([bins.children(j) for j in range(len(bins.best))])
    assert (kids[fine] == 1).all() and (kids[~fine] == S.CHILDREN_PER_BIN).all()


def test_policy_names_of_points_run_the_points_numbers():
    fam = FAMILIES["combined@threshold"]
    params = Space(fam, 4).decode(np.array([[0.3, 0.4, 0.5, 0.6]]))
    name = policy_name(fam, params[0])
    from agents.spec import make_policy

    pol = make_policy(name.split("@")[0])
    np.testing.assert_allclose(pol.trigger.params(4), params[0], rtol=1e-11)


def test_stale_or_missing_front_files_are_refused(tmp_path):
    path = F.default_front_path({"scenario": "paper"})
    data = F.load_front(path, {"scenario": "paper"})  # the shipped one is current
    assert data["key"]["trigger_semantics"] == F.T.TRIGGER_SEMANTICS
    with pytest.raises(F.StaleFrontError, match=r"omega.*python -m train.tune"):
        F.load_front(path, {"scenario": "paper", "scenario_kwargs": {"omega": 10.0}})
    with pytest.raises(F.StaleFrontError, match="decision_period"):
        F.load_front(path, {"scenario": "paper", "decision_period": 0.1})
    # the reward weights do not change the front
    F.load_front(path, {"scenario": "paper", "comm_cost": 2.0})
    old = dict(data)
    old["key"] = {**data["key"], "trigger_semantics": F.T.TRIGGER_SEMANTICS - 1}
    stale = tmp_path / "paper.json"
    stale.write_text(json.dumps(old))
    with pytest.raises(F.StaleFrontError, match=r"trigger_semantics.*--write-front"):
        F.load_front(stale, {"scenario": "paper"})
    with pytest.raises(F.StaleFrontError, match="no tuned front"):
        F.load_front(tmp_path / "missing.json", {"scenario": "paper"})


def test_a_lower_threshold_floor_keeps_the_front_valid(tmp_path):
    """Under an eps_min below the file's, no point of the front acts otherwise: native points
    do not read it and no threshold-mode point goes below the file's floor. A higher eps_min,
    or a point below the file's floor, makes the file stale."""
    path = F.default_front_path({"scenario": "paper"})
    data = F.load_front(path, {"scenario": "paper"})
    assert F.threshold_floor(data) == pytest.approx(data["key"]["eps_min"])
    F.load_front(path, {"scenario": "paper", "eps_min": 0.002})
    with pytest.raises(F.StaleFrontError, match="eps_min"):
        F.load_front(path, {"scenario": "paper", "eps_min": 0.02})
    low = json.loads(json.dumps(data))
    low["curves"]["event (one-parameter)"][0]["policy"] = "event:0.005@threshold"
    clipped = tmp_path / "paper.json"
    clipped.write_text(json.dumps(low))
    with pytest.raises(F.StaleFrontError, match="eps_min"):
        F.load_front(clipped, {"scenario": "paper", "eps_min": 0.002})
    # The same threshold-mode point on the same episodes under both floors.
    name = next(p["policy"] for p in data["curves"]["tuned"] if p["policy"].endswith("@threshold"))
    a, b = (evaluate([name], 4, 10**6, horizon=2.0, eps_min=e)[name] for e in (0.01, 0.002))
    assert a["broadcast_rate"] == b["broadcast_rate"]
    assert a["nav_ideal_error_mean"] == pytest.approx(b["nav_ideal_error_mean"], rel=1e-6)


def test_shipped_front_is_dense_and_holds_parameters():
    data = F.load_front(F.default_front_path({"scenario": "paper"}), {"scenario": "paper"})
    tuned = data["curves"]["tuned"]
    rates = np.array(sorted(e["train"]["rate"] for e in tuned))
    inside = rates[(rates >= 0.5) & (rates <= 10.0)]
    assert rates[0] <= 0.5 and rates[-1] >= 10.0
    # Adjacent rates around and inside [0.5, 10] /s, the neighbours just outside included.
    seq = np.r_[rates[rates < 0.5][-1:], inside, rates[rates > 10.0][:1]]
    assert np.max(seq[1:] / seq[:-1]) <= 1.10
    for e in tuned:
        fam = FAMILIES[e["space"].split("/")[0]]
        assert e["policy"] == policy_name(fam, np.asarray(e["params"]))


def test_a_point_on_a_soft_bound_is_reported_and_a_hard_bound_is_not():
    fam = FAMILIES["combined@native"]
    inside = np.array([[d.value(0.5) for d in fam.dims]] * 4)
    assert bound_hits("combined@native", inside) == []
    on_c0 = inside.copy()
    on_c0[2, 0] = fam.dims[0].hi  # one agent's level on the box's top (per-degree sets)
    assert bound_hits("combined@native/degree", on_c0) == ["c0"]
    # The decaying term switched off (c1 at its floor), and the offset at a level that no
    # longer matters, are the rule's own limits, not the box's.
    off = inside.copy()
    off[:, 1] = fam.dims[1].lo
    off[:, 0] = fam.dims[0].lo
    assert bound_hits("combined@native", off) == []
    held = np.array([[FAMILIES["combined@threshold"].dims[0].lo, 0.1, 0.5, 0.01]] * 4)
    assert bound_hits("combined@threshold", held) == []  # the env's threshold floor
    pts = [Point("combined@native", None, on_c0, 2.0, 0.03, -15.0),
           Point("combined@native", None, on_c0, 12.5, 0.005, -15.0)]
    assert TU.front_bound_hits(pts) == [{"space": "combined@native", "rate": 2.0,
                                         "parameters": ["c0"]}]  # fmt: skip


@pytest.mark.parametrize("env_kwargs", [{"scenario": "paper"}, {
    "scenario": "paper", "channel": "delay:0.05+bernoulli:0.3+acks"}])  # fmt: skip
def test_no_shipped_front_point_is_stopped_by_its_box(env_kwargs):
    # The paper front of 2026-12-21 sat on c0's floor at every rate over 2.5-10 /s, and the one
    # of the next day on the dynamic rule's eta0 and beta at 0.65-0.72 /s: each time its box
    # made the bar weaker than the rules are.
    data = F.load_front(F.default_front_path(env_kwargs), env_kwargs)
    inside = [e for e in data["curves"]["tuned"] if 0.5 <= e["train"]["rate"] <= 10.0]
    recorded = [(h["space"], h["rate"], h["parameters"]) for h in data["bound_hits"]]
    assert recorded == [(e["space"], e["train"]["rate"], bound_hits(e["space"], e["params"]))
                        for e in inside if bound_hits(e["space"], e["params"])]
    assert recorded == []


def trigger_code_digest() -> str:
    """A digest of the kernel's trigger code without comments, docstrings and layout."""
    import ast
    import hashlib
    import inspect
    import textwrap

    from navenv import _kernel as K

    names = ("trigger_phi", "_gap_range", "_degree", "_lap_hat_inf", "_dynamic_eta",
             "_held_spread", "_accept_state", "_trial_state", "_stateful", "_locate_and_step",
             "_phi_at", "_fire", "_spread_range", "_gap_sq_range", "_dynamic_phi",
             "_ys_range", "_exp_cache_clear", "_exp_cached")
    parts = []
    for n in names:
        f = getattr(K, n)
        tree = ast.parse(textwrap.dedent(inspect.getsource(getattr(f, "py_func", f))))
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                node.body = body[1:] or [ast.Pass()]
        parts.append(ast.dump(tree))
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def test_kernel_trigger_code_is_pinned_to_its_semantics_version():
    # A change of the kernel's trigger code must raise navenv.triggers.TRIGGER_SEMANTICS and
    # regenerate the fronts (python -m train.tune --write-front ...): this pins the code. A
    # change that keeps every result that ran before (a fix for a case that raised) may add its
    # digest to the current version instead; say so in the commit.
    digest = trigger_code_digest()
    assert digest in PINNED.get(F.T.TRIGGER_SEMANTICS, ()), (
        f"the kernel's trigger code changed (digest {digest}): raise TRIGGER_SEMANTICS in "
        "navenv/triggers.py, regenerate train/fronts/*.json and pin the new digest here"
    )


# 4e555bc74972773f: the same code with non-literal one-copy arguments and two trigger checks
# called through _phi_at instead of inlined (a shorter cold compile, the same numbers).
# b6b9dbb5bc41ef8b: a branch for the plug-in kind (TRIG_PLUGIN) added; the built-in kinds'
# branches are unchanged (tests/test_codegen.py and the agreement tests pin their numbers).
# 74bfe4d63d0a7848: the degree and ||(Lap yhat)_i|| of three branches in two inlined helpers
# (the same operations in the same order), which the digest now covers.
# 5b5545180f3d175e: a branch for the re-sending kind (TRIG_RESEND, with its state term) and
# the channel's acknowledgements added; the other kinds' code and numbers are unchanged.
# 983e7c6d472253a0: the network read by name (KernelNet), and the internal state of a trigger
# carried by _trial_state/_accept_state (the dynamic trigger's eta, or a plug-in's state): the
# dynamic trigger calls the same _dynamic_eta, so the built-ins' numbers are unchanged.
# 5a5a47505b0c12a6: _locate_and_step takes its arguments in named tuples (the copies' state,
# outputs, channel, scratch and generated steps) and unpacks them: the same operations (the
# agreement and codegen tests pin the numbers).
# c0047e1fc6660e07: the dynamic rule's trigger function called (_dynamic_phi), it and eta
# with the loops over copies innermost (_spread_range, _gap_sq_range; the digest now covers
# the three), and eta's five exponentials of a piece cached in Q by beta h: the same
# operations per copy (python -m benchmarks.ab --base REF --digests, the dynamic rule
# included, gives the same sha256 in both trees), 1.75 times as fast on one thread.
# 500f185589debeb1: the navigator output over copies in one helper (_ys_range) that _gap_range,
# _gap_sq_range and _dynamic_eta call, the same operations (the same digests again).
# 5eb75933fbb69d78: the decaying and combined rules take exp(-alpha t) once per copy and alpha
# (_exp_cached: the agents of a copy share t), the same expression of the same operands (the
# same digests, a decaying rule with per-agent alphas among them; the digest covers the two).
PINNED = {2: {"786bea7f3664270a", "4e555bc74972773f", "b6b9dbb5bc41ef8b", "74bfe4d63d0a7848",
              "5b5545180f3d175e", "983e7c6d472253a0", "5a5a47505b0c12a6", "c0047e1fc6660e07",
              "500f185589debeb1", "5eb75933fbb69d78"}}


def test_the_level_slice_scales_only_the_threshold_level_and_holds_the_point():
    p = Point("combined@native/degree", np.zeros(4),
              np.array([[0.01, 0.2, 0.5, 0.03], [0.02, 0.3, 0.5, 0.03]] * 2), 1.6, 0.03, -14.0, 0)
    names = TU.level_slice(p)
    assert len(names) == len(TU.LEVEL_FACTORS) and 1.0 in TU.LEVEL_FACTORS
    assert policy_name(FAMILIES["combined@native"], p.params) in names
    for f, name in zip(TU.LEVEL_FACTORS, names, strict=True):
        body = name.removeprefix("combined:").removesuffix("@native")
        rows = np.array([[float(v) for v in g.split(",")] for g in body.split("/")])
        np.testing.assert_allclose(rows[:, 0], f * p.params[:, 0], rtol=1e-11)
        np.testing.assert_array_equal(rows[:, 1:], p.params[:, 1:])


def test_a_degree_rate_of_0_turns_the_per_degree_search_off(tmp_path):
    # (The default, 1.2, searches per degree class: test_tune_ray.py's run checks that.)
    off = TU.main(["--horizon", "2", "--spaces", "event@native", "--episodes", "4",
                   "--heldout-episodes", "2", "--workers", "1", "--threads", "1",
                   "--degree-rate", "0", "--json", str(tmp_path / "f.json"),
                   "--points", str(tmp_path / "points.jsonl")])  # fmt: skip
    assert off["degree"] is None and not any(k.endswith("/degree") for k in off["families"])
    # --points: every searched point, the front's among them (with their search numbers).
    rows = [json.loads(line) for line in (tmp_path / "points.jsonl").read_text().splitlines()]
    assert len(rows) > len(off["curves"]["tuned"]) and {r["space"] for r in rows} == {
        "event@native"}
    searched = {json.dumps(r["params"]) for r in rows}
    assert all(json.dumps(p["params"]) in searched for p in off["curves"]["tuned"])


def test_a_warm_started_front_file_keeps_the_record_of_its_start(tmp_path):
    args = ["--horizon", "2", "--spaces", "event@native", "--episodes", "4",
            "--heldout-episodes", "2", "--workers", "1", "--threads", "1", "--degree-rate", "0",
            "--rounds-per-parameter", "0.3"]  # fmt: skip
    first = TU.main([*args, "--json", str(tmp_path / "a.json")])
    second = TU.main([*args, "--spaces", "decaying@threshold", "--warm-start",
                      str(tmp_path / "a.json"), "--json", str(tmp_path / "b.json")])
    assert "warm_start" not in first
    assert second["warm_start"]["command"] == first["command"]
    assert second["warm_start"]["training"]["spaces"] == first["training"]["spaces"]
    # The space not searched again keeps its points: validated with the new ones, in the
    # families and, where no new point beats them, on the front.
    carried = second["training"]["spaces"]["carried"]
    assert carried == {"points": len(first["curves"]["tuned"]), "spaces": ["event@native"]}
    assert len(second["families"]["event@native"]) > 0
    old = {(e["policy"], e["heldout"]["broadcast_rate"]) for e in first["curves"]["tuned"]}
    kept = [e for e in second["curves"]["tuned"] if e["space"] == "event@native"]
    assert kept and {(e["policy"], e["heldout"]["broadcast_rate"]) for e in kept} <= old
    saved = json.loads((tmp_path / "b.json").read_text())
    assert saved["warm_start"]["training"] == json.loads(json.dumps(first["training"]))
