"""``python -m train.imitate``: can a decentralized policy learn the rollout planner's decisions?

The rollout planner (``train.planner``) lands 10-14 % below the tuned envelope at 1.2-1.9 /s,
where the learned triggers reach about 5 %. It improves on its base trigger by forcing a
broadcast now and then on top of it. This tool asks whether a policy that reads one agent's own
observation can learn *when*.

1. **Labels.** The planner runs on training episodes (seeds from :data:`TRAIN_SEED`). At each
   decision instant it scores every candidate by its rollout to the horizon
   (:meth:`~train.planner.RolloutPlanner.candidate_costs`), and agent i's **advantage** is
   ``A_i = cost(only i broadcasts now) - cost(everyone follows the base)``: negative where a
   forced broadcast of i pays.
2. **Classifier.** An MLP reads the agent's observation and, for a gap-threshold base, the base
   rule's signals (gap over threshold, log threshold, ``||(Lap yhat)_i||``, degree), and
   predicts ``A_i < -tol``. It is fitted on the first episodes and judged on the last ones
   (``--validation``), by AUC and by the one-step gain: the summed advantage of the
   decisions it would force at the cut that gains most there, as a fraction of the oracle's
   (every negative advantage taken). With ``--features global`` it also reads the whole
   network's state (a diagnostic of the information, not a deployable policy).
3. **Policy.** :class:`ImitatedPolicy` forces a broadcast where the classifier's logit is above
   that cut, the base trigger running natively between decisions (the planner's own action
   space). ``--eval-episodes`` runs it on held-out episodes against the tuned envelope, paired.

Restricted to the ideal channel, as the planner is.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings

import numpy as np

from agents.base import NativeBase, Policy
from navenv.env_core import NCSCore
from navenv.errors import InvalidArgumentError
from train.evaluate import EVAL_SEED, add_env_arguments, env_kwargs_from_args, evaluate
from train.files import atomic_write_text, json_default
from train.front import default_front_path, env_key, load_front
from train.planner import BROADCAST, FOLLOW, RolloutPlanner, _trigger_of, base_for, lam_for_rate

__all__ = ["TRAIN_SEED", "ImitatedPolicy", "collect", "fit_classifier", "gain_curve", "main",
           "run", "single_rows"]

#: First training episode of the imitation (training seeds stay below ``EVAL_SEED``).
TRAIN_SEED = 300_000
#: An advantage below ``-TOL`` counts as a decision that pays (cost units: error + lam rate).
TOL = 1e-5


def single_rows(cands: np.ndarray) -> np.ndarray:
    """(N,) the row of ``cands`` in which agent i alone broadcasts and the rest follow."""
    N = cands.shape[1]
    rows = [np.flatnonzero((cands == np.where(np.eye(N, dtype=bool)[i], BROADCAST, FOLLOW)).all(
        axis=1)) for i in range(N)]  # fmt: skip
    if any(r.size != 1 for r in rows):
        raise InvalidArgumentError("imitate: the planner's candidates lack a single broadcast")
    return np.array([int(r[0]) for r in rows])


def collect(base, lam: float, env_kwargs: dict, episodes: int, seed: int = TRAIN_SEED, *,
            threads: int = 2, with_state: bool = False, progress=None) -> dict:
    """Run the planner (base ``base``, price ``lam``) on ``episodes`` episodes from ``seed`` and
    record, at each decision instant of each live copy, the observations ``obs`` (M, N, D), the
    advantages ``adv`` (M, N) (module docstring), the planner's broadcasts ``action`` (M, N),
    the copy ``episode`` (M,) and, with
    ``with_state``, the global state ``state`` (M, state_dim)."""
    planner = RolloutPlanner(base, lam, threads=threads)
    core = NCSCore(episodes, autoreset=False, threads=threads, **planner.native_env_kwargs(),
                   **env_kwargs)  # fmt: skip
    planner.bind(core)
    single = single_rows(planner.cands)
    obs, _ = core.reset(seed=seed)
    rec = {"obs": [], "adv": [], "action": [], "episode": [], "state": []}
    t0 = time.perf_counter()
    for k in range(core.cfg.max_cycles):
        idx, cost = planner.candidate_costs()
        if not idx.size:
            break
        rec["obs"].append(obs[idx])
        rec["adv"].append(cost[:, single] - cost[:, [0]])
        rec["episode"].append(idx)
        if with_state:
            rec["state"].append(core.state_array()[idx])
        act = planner.decide(idx, cost)
        rec["action"].append(act[idx])
        obs, _, term, trunc, _ = core.step(act)
        if progress and (k + 1) % 50 == 0:
            progress(f"labels: decision {k + 1}/{core.cfg.max_cycles} "
                     f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
        if (term[:, 0] | trunc[:, 0]).all():
            break
    out = {key: np.concatenate(v) for key, v in rec.items() if v}
    # inf - inf where a rollout diverged: such a decision teaches nothing.
    out["adv"] = np.nan_to_num(out["adv"], nan=np.inf, posinf=np.inf)
    return out


def fit_classifier(X: np.ndarray, y: np.ndarray, *, weight: np.ndarray | None = None,
                   hidden=(64, 64), epochs: int = 40, lr: float = 1e-3, seed: int = 0):
    """An MLP (``agents.torch_policy.build_actor``) fitted to the labels ``y`` (0/1) by
    cross-entropy on standardised ``X``, each sample weighted by ``weight`` (default: the two
    classes weighted alike); returns ``(net, mean, std)``."""
    import torch

    from agents.torch_policy import build_actor

    torch.manual_seed(seed)
    mu, sd = X.mean(axis=0), X.std(axis=0) + 1e-6
    net = build_actor(X.shape[1], hidden, 1, 1.0)
    Xt = torch.tensor((X - mu) / sd, dtype=torch.float32)
    yt = torch.tensor(y, dtype=torch.float32)
    pos = float(np.mean(y))
    pos_weight = torch.tensor((1 - pos) / max(pos, 1e-6)) if weight is None else None
    wt = None if weight is None else torch.tensor(np.asarray(weight) / np.mean(weight),
                                                  dtype=torch.float32)  # fmt: skip
    lossf = torch.nn.functional.binary_cross_entropy_with_logits
    opt = torch.optim.Adam(net.parameters(), lr)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        perm = torch.randperm(len(X), generator=gen)
        for i in range(0, len(X), 4096):
            sel = perm[i : i + 4096]
            loss = lossf(net(Xt[sel])[:, 0], yt[sel], weight=None if wt is None else wt[sel],
                         pos_weight=pos_weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
    net.eval()
    return net, mu, sd


def gain_curve(scores: np.ndarray, adv: np.ndarray) -> dict:
    """Force the decisions whose score is above a cut: the cut with the lowest summed advantage
    (the one-step gain; never forcing gains 0), against the oracle's (every negative
    advantage). Also the AUC of ``scores`` for ``adv < -TOL``, the precision of the top 50, the
    mean gain of a decision that pays and the median cost of one that does not."""
    from scipy.stats import rankdata

    adv = np.asarray(adv, dtype=np.float64)
    order = np.argsort(-scores, kind="stable")
    cum = np.cumsum(adv[order])
    j = int(np.argmin(cum))
    take = cum[j] < 0.0
    pos = adv < -TOL
    npos, nneg = int(pos.sum()), int((~pos).sum())
    auc = math.nan
    if npos and nneg:
        r = rankdata(scores)
        auc = float((r[pos].sum() - npos * (npos + 1) / 2) / (npos * nneg))
    oracle = float(adv[adv < 0].sum())
    return {
        "cut": float(scores[order[j]]) if take else math.inf,
        "forced": j + 1 if take else 0, "gain": float(cum[j]) if take else 0.0,
        "oracle_gain": oracle, "captured": (float(cum[j]) / oracle if take and oracle else 0.0),
        "auc": auc, "positives": npos, "decisions": int(adv.size),
        "top50_precision": float(pos[order[:50]].mean()) if adv.size else math.nan,
        "paying_mean": float(adv[pos].mean()) if npos else math.nan,
        "wrong_median": float(np.median(adv[~pos])) if nneg else math.nan,
    }  # fmt: skip


class ImitatedPolicy(NativeBase, Policy):
    """Force a broadcast where the fitted classifier's logit is above ``cut``; the base trigger
    runs natively between decisions. ``net=None`` or ``cut=inf`` is the base alone."""

    family = "imitated"
    params = ()
    modes = ("native",)
    preferred_mode = "native"

    def __init__(self, base, *, net=None, mean=None, std=None, cut: float = math.inf,
                 global_state: bool = False, name: str | None = None) -> None:
        self.base = base
        self.net, self.mean, self.std, self.cut = net, mean, std, float(cut)
        self.global_state = bool(global_state)
        self.needs_state = self.global_state
        self.name = name or "imitated"

    def features(self, obs: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
        """(B N, F): each agent's observation, the base rule's signals where it is a gap
        threshold, and with ``global_state`` the state and the agent's one-hot index."""
        b = self.binding
        B, N = obs.shape[:2]
        cols = [np.asarray(obs, dtype=np.float64)]
        if self.base.gap_threshold:
            lap = b.lap_hat_inf(obs)
            eps = np.maximum(self.base.threshold(b.time(obs), lap, N=N), 1e-12)
            cols.append(np.stack([b.gap_inf(obs) / eps, np.log(eps), lap,
                                  np.broadcast_to(b.in_degree, (B, N))], axis=-1))  # fmt: skip
        if self.global_state:
            cols.append(np.broadcast_to(np.asarray(state)[:, None, :], (B, N, state.shape[1])))
            cols.append(np.broadcast_to(np.eye(N), (B, N, N)))
        return np.concatenate(cols, axis=-1).reshape(B * N, -1)

    def scores(self, obs: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
        """The classifier's logits (B N,)."""
        import torch

        x = torch.tensor((self.features(obs, state) - self.mean) / self.std, dtype=torch.float32)
        with torch.no_grad():
            return self.net(x)[:, 0].numpy().astype(np.float64)

    def _act(self, obs, state):
        B, N, _ = obs.shape
        if self.net is None or self.cut == math.inf:
            return np.zeros((B, N), dtype=np.int64)
        return (self.scores(obs, state) > self.cut).astype(np.int64).reshape(B, N)


def run(env_kwargs: dict, base, lam: float, *, episodes: int = 64, validation: int = 16,
        features: str = "local", loss: str = "balanced", epochs: int = 40, hidden=(64, 64),
        seed: int = TRAIN_SEED,
        threads: int = 2, progress=None) -> tuple[dict, ImitatedPolicy]:
    """Labels on ``episodes`` training episodes, the classifier fitted on all but the last
    ``validation`` and judged on those; returns the diagnostics and the policy at the cut that
    gains most on the validation episodes. ``loss="gain"`` weights each decision by its
    advantage's size, so that the fit's cross-entropy follows the one-step gain."""
    if loss not in ("balanced", "gain"):
        raise InvalidArgumentError(f"loss: 'balanced' or 'gain', got {loss!r}")
    if not 0 < validation < episodes:
        raise InvalidArgumentError(
            f"validation: needs 0 < validation < episodes, got {validation} of {episodes}")
    if env_kwargs.get("channel"):
        raise InvalidArgumentError("channel: the planner (and so this tool) runs on the ideal "
                                   "channel only")  # fmt: skip
    t0 = time.perf_counter()
    glob = features == "global"
    data = collect(base, lam, env_kwargs, episodes, seed, threads=threads, with_state=glob,
                   progress=progress)  # fmt: skip
    t_labels = time.perf_counter() - t0
    pol = ImitatedPolicy(base, global_state=glob, name=f"imitated:{lam:.4g}")
    pol.bind(NCSCore(1, threads=1, **pol.native_env_kwargs(), **env_kwargs))
    X = pol.features(data["obs"], data.get("state"))
    adv = data["adv"].reshape(-1)
    ep = np.repeat(data["episode"], data["adv"].shape[1])
    ok = np.isfinite(adv)
    fit_rows = ok & (ep < episodes - validation)
    val_rows = ok & (ep >= episodes - validation)
    net, mu, sd = fit_classifier(
        X[fit_rows], (adv[fit_rows] < -TOL).astype(np.float32), hidden=hidden, epochs=epochs,
        weight=np.abs(adv[fit_rows]) if loss == "gain" else None)
    pol.net, pol.mean, pol.std = net, mu, sd
    scores = pol.scores(data["obs"], data.get("state"))
    report = gain_curve(scores[val_rows], adv[val_rows])
    pol.cut = report["cut"]
    report.update({
        "loss": loss, "fit_captured": gain_curve(scores[fit_rows], adv[fit_rows])["captured"],
        "lam": lam, "episodes": episodes, "validation": validation, "features": features,
        "fit_decisions": int(fit_rows.sum()), "fit_positives": int((adv[fit_rows] < -TOL).sum()),
        "label_seconds": t_labels, "seconds": time.perf_counter() - t0,
    })  # fmt: skip
    return report, pol


def judge(pol: ImitatedPolicy, front: dict, base_name: str, env_kwargs: dict, episodes: int, *,
          threads: int = 2) -> dict:
    """The policy and its base on ``episodes`` held-out episodes, each against the tuned
    envelope at its own rate (paired), and the policy against its base (paired)."""
    from train.evaluate import mean_ci
    from train.tune import front_results

    res, env = front_results(front, episodes, EVAL_SEED, extra=[base_name], threads=threads,
                             env_kwargs=env_kwargs)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res.update(evaluate([pol], episodes, EVAL_SEED, threads=threads, **env_kwargs))
    rows = {}
    for name in (pol.name, base_name):
        r = res[name]
        rows[name] = {"rate": r["broadcast_rate"], "error": r["nav_ideal_error_mean"],
                      "return": r["return_mean"],
                      "envelope_difference": env.paired_difference(r)}  # fmt: skip
    per = {n: np.asarray(res[n]["per_episode"]["nav_ideal_error_mean"]) for n in rows}
    m, ci = mean_ci(per[pol.name] - per[base_name])
    rows[pol.name]["vs_base"] = {"mean": m, "ci95": ci}
    return rows


def _pct(d: dict) -> str:
    if d.get("mean") is None:
        return d.get("reason", "-")
    e = d["envelope_error"]
    return f"{100 * d['relative']:+.1f} % [{100 * d['ci95'][0] / e:+.1f}, " \
           f"{100 * d['ci95'][1] / e:+.1f}]"


def main(argv=None) -> dict:
    """The CLI: labels, classifier, diagnostics, and the held-out comparison."""
    ap = argparse.ArgumentParser(prog="python -m train.imitate", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_env_arguments(ap)
    ap.add_argument("--front", help="front file (default train/fronts/<scenario>.json)")
    ap.add_argument("--rate", type=float, default=1.2,
                    help="the planner's price is where the front is tangent at this rate")
    ap.add_argument("--lam", type=float, help="the planner's price (instead of --rate)")
    ap.add_argument("--episodes", type=int, default=64, help=f"training episodes from "
                    f"{TRAIN_SEED}, labelled by the planner")
    ap.add_argument("--validation", type=int, default=16,
                    help="the last this many of them judge the classifier and choose its cut")
    ap.add_argument("--features", choices=("local", "global"), default="local",
                    help="global: also the network's whole state (a diagnostic)")
    ap.add_argument("--loss", choices=("balanced", "gain"), default="balanced",
                    help="the two classes weighted alike, or each decision by its advantage")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--eval-episodes", type=int, default=200,
                    help=f"held-out episodes from {EVAL_SEED} for the comparison (0: none)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", metavar="PATH", help="write the report as JSON")
    args = ap.parse_args(argv)
    env_kwargs = env_kwargs_from_args(args)
    if env_kwargs.get("channel"):
        ap.error("--channel: imitation labels the ideal channel's deterministic planner only "
                 "(under a channel its choices are sampled; see python -m train.planner "
                 "--channel)")
    front = load_front(args.front or default_front_path(env_kwargs), env_kwargs)
    lam = args.lam if args.lam is not None else lam_for_rate(front, args.rate)
    entry = base_for(front, lam)
    base = _trigger_of(entry)

    def say(msg):
        print(msg, file=sys.stderr, flush=True)

    say(f"planner at lam {lam:.4g} over {entry['policy'][:70]}")
    report, pol = run(env_kwargs, base, lam, episodes=args.episodes,
                      validation=args.validation, features=args.features, loss=args.loss,
                      epochs=args.epochs,
                      threads=args.threads, progress=say)  # fmt: skip
    print(f"labels: {report['fit_decisions']} agent-decisions to fit, "
          f"{report['fit_positives']} where a forced broadcast pays "
          f"({report['label_seconds']:.0f} s)")
    print(f"validation ({report['decisions']} agent-decisions, {report['positives']} that pay): "
          f"AUC {report['auc']:.3f}, top-50 precision {report['top50_precision']:.2f}; "
          f"best cut forces {report['forced']}, one-step gain {report['gain']:.4g} of the "
          f"oracle's {report['oracle_gain']:.4g} ({100 * report['captured']:.1f} %); a decision "
          f"that pays gains {-report['paying_mean']:.3g} on average, one that does not costs "
          f"{report['wrong_median']:.3g} (median); on its own fit decisions the classifier "
          f"captures {100 * report['fit_captured']:.1f} %")
    out = {"report": report, "base": entry["policy"], "key": env_key(env_kwargs)}
    if args.eval_episodes and args.features == "global":
        print("no held-out comparison: a classifier of the global state is a diagnostic, not a "
              "deployable policy")
    elif args.eval_episodes:
        rows = judge(pol, front, entry["policy"], env_kwargs, args.eval_episodes,
                     threads=args.threads)  # fmt: skip
        print(f"{'policy':<24}{'rate':>7}{'error':>10}{'return':>9}  vs tuned envelope")
        for name, r in rows.items():
            print(f"{name[:22]:<24}{r['rate']:7.3f}{r['error']:10.5f}{r['return']:9.2f}  "
                  f"{_pct(r['envelope_difference'])}")
        vb = rows[pol.name]["vs_base"]
        print(f"imitated minus base error: {vb['mean']:+.3g} [{vb['ci95'][0]:+.3g}, "
              f"{vb['ci95'][1]:+.3g}] on {args.eval_episodes} held-out episodes")
        out["heldout"] = rows
    out["command"] = "python -m train.imitate " + " ".join(argv if argv is not None else
                                                           sys.argv[1:])  # fmt: skip
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=1, default=json_default))
    return out


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice and a cold cache's compile side by side
    main()
