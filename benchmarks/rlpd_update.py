"""RLPD update speed: robozoo's batched ensemble update against a per-critic loop and torchrl's REDQLoss.

Shapes (issue 3): E=10 critics, Z=2, B=256, hidden 256x256 (LayerNorm), obs 17, action 6,
G=20. One *update* is what RLPD does per env step: G critic steps (each: ã' ~ π(·|s'),
target over Z target critics, critic loss over all E, backward, Adam, Polyak update), then
one actor step and one temperature step. ``*_steps_per_s`` = critic gradient steps per
second = G / (seconds per update); torchrl's ``REDQLoss`` does critic + actor + α in every
step (its design), so its rate counts full updates.

Keys: ``robozoo_steps_per_s`` is the recipes' path (``robozoo_config``): ``Updater(compile=True)``
drawing its minibatches from two torchrl buffers through :class:`~robozoo.replay.SymmetricSampler`
(``robozoo_compiled_with_sampler``; ``robozoo_with_sampler`` eager under ``--no-compile``);
``robozoo_sampler_free_steps_per_s`` is the same update on pre-built minibatches
(``robozoo_compiled``, or ``robozoo_eager`` = the default ``Updater`` with fused Adam). ``vs_torchrl_redq`` is
the headline over torchrl's ``REDQLoss``. ``split_ms_per_critic_step`` times the eager
recipes' path part by part (one env step's ``sample_many(G)`` / G, forward + backward, Adam,
Polyak, and the actor + α step / G; best of the rounds), ``sampling_fraction`` the sample's share
of their sum. Every variant also has its own
``<variant>_steps_per_s``: ``robozoo_eager``; ``robozoo_foreach_adam`` (foreach instead of
fused Adam); ``robozoo_no_malloc_tune`` (glibc's default allocator thresholds, i.e.
without :func:`~robozoo.trainers.tune_malloc`; it runs in a spawned child process, in turn
with the others); ``robozoo_1thread`` (``torch.set_num_threads(1)``: what is left when
another process holds the second core); ``robozoo_with_sampler``. ``loop_steps_per_s``
and ``torchrl_redq_steps_per_s`` are the baselines; ``roofline_fraction`` = achieved
matmul FLOP/s of the headline variant / ``matmul_gflops``.

Every variant runs in this process on the same pre-built minibatches (sampling excluded,
except the ``*_with_sampler`` ones), interleaved round by round, and each rate is
the best update of ``--rounds`` x ``--updates`` (best-of-N), so background load hits
every variant alike. ``matmul_gflops`` is the best fp32 square matmul (1024 and 2048) of
the same rounds.

FLOPs (``update_gflop``, matmul FLOPs only, 2·m·n·k per GEMM; elementwise work ignored),
per critic step: critic forward E·2B·(|S+A|·H + H·H + H) = 0.367 G, its backward (weight
grads of every layer + input grads of all but the first layer) 0.704 G, target forward of
the Z evaluated members 0.073 G, actor forward on s' 0.037 G; plus 1/G of the actor step
(actor fwd+bwd, E critics forward and backward to the action, 0.844 G). The issue's rule of
thumb (3x critic forward + E target critics + actor) would give 1.51 G;
``update_gflop_issue_rule`` reports it, but the fraction uses the FLOPs that actually run.

    python benchmarks/rlpd_update.py [--threads 2] [--rounds 5] [--updates 2] [--no-compile] [--quick]
"""

from __future__ import annotations

import argparse
import multiprocessing
import json
import os
import sys
import time
import warnings
from copy import deepcopy

import torch
from tensordict import TensorDict
from torch import nn

from robozoo.agents import EnsembleCritic, RLPDLoss, make_actor, tanh_normal_sample
from robozoo.trainers import Updater, tune_malloc
from robozoo.replay import SymmetricSampler, make_offline_buffer, make_online_buffer

E, Z, B, H, OBS, ACT, G = 10, 2, 256, 256, 17, 6, 20
GAMMA, TAU, LR = 0.99, 0.005, 3e-4


# -- FLOPs ------------------------------------------------------------------------------------------

def flops() -> dict[str, float]:
    """Analytic matmul FLOPs (see the module docstring)."""
    sa = OBS + ACT
    fwd_member = 2 * B * (sa * H + H * H + H)
    critic_fwd = E * fwd_member
    critic_bwd = critic_fwd + E * 2 * B * (H * H + H)  # weight grads + input grads (not layer 1's input)
    target = Z * fwd_member
    actor_fwd = 2 * B * (OBS * H + H * H + H * 2 * ACT)
    actor_bwd = actor_fwd + 2 * B * (H * H + H * 2 * ACT)
    actor_step = actor_fwd + actor_bwd + critic_fwd + E * 2 * B * (H * H + H + sa * H)
    step = critic_fwd + critic_bwd + target + actor_fwd + actor_step / G
    return {"update_gflop": step / 1e9, "update_gflop_issue_rule": (3 * critic_fwd + critic_fwd + actor_fwd) / 1e9}


# -- data -------------------------------------------------------------------------------------------

def make_batches(n: int, seed: int = 0) -> list[TensorDict]:
    g = torch.Generator().manual_seed(seed)
    flag = torch.zeros(B, 1, dtype=torch.bool)
    return [TensorDict({"observation": torch.randn(B, OBS, generator=g), "action": torch.rand(B, ACT, generator=g) * 2 - 1,
                        "next": {"observation": torch.randn(B, OBS, generator=g), "reward": torch.randn(B, 1, generator=g),
                                 "done": flag, "terminated": flag}}, [B]) for _ in range(n)]


def cycler(batches: list[TensorDict]):
    state = {"i": 0}

    def sample() -> TensorDict:
        state["i"] = (state["i"] + 1) % len(batches)
        return batches[state["i"]]

    return sample


# -- the variants: each returns a callable running ONE update (G critic steps + actor + alpha) -----

def robozoo_update(batches, *, adam_impl: str = "fused", compile: bool = False, sampler=None):
    torch.manual_seed(0)
    critic = EnsembleCritic(OBS, ACT, num_qs=E, hidden=H, depth=2)
    loss = RLPDLoss(make_actor(OBS, ACT), critic, num_min_qs=Z, gamma=GAMMA)
    updater = Updater(loss, utd_ratio=G, tau=TAU, lr=LR, adam_impl=adam_impl, compile=compile)
    sample = sampler if sampler is not None else cycler(batches)
    return lambda: updater.step(sample)


def time_split(batches, sampler) -> dict[str, float]:
    """Seconds per critic step of each part of one eager update on the recipes' path (see the module docstring)."""
    from robozoo.trainers.update import soft_update_

    torch.manual_seed(0)
    loss = RLPDLoss(make_actor(OBS, ACT), EnsembleCritic(OBS, ACT, num_qs=E, hidden=H, depth=2), num_min_qs=Z, gamma=GAMMA)
    updater = Updater(loss, utd_ratio=G, tau=TAU, lr=LR)

    def one() -> dict[str, float]:
        t = {"sample": 0.0, "forward_backward": 0.0, "adam": 0.0, "polyak": 0.0, "actor_alpha": 0.0}
        t0 = time.perf_counter()
        minibatches = sampler.sample_many(G).unbind(0)
        t["sample"] = time.perf_counter() - t0
        for td in minibatches:
            t0 = time.perf_counter()
            updater.critic_optimizer.zero_grad(set_to_none=True)
            updater._critic_loss(td).get("loss_critic").backward()
            t1 = time.perf_counter()
            updater.critic_optimizer.step()
            t2 = time.perf_counter()
            soft_update_(updater._targets, updater._sources, TAU)
            t3 = time.perf_counter()
            t["forward_backward"] += t1 - t0
            t["adam"] += t2 - t1
            t["polyak"] += t3 - t2
        t0 = time.perf_counter()
        updater.actor_step(td)
        t["actor_alpha"] = time.perf_counter() - t0
        return {k: v / G for k, v in t.items()}

    return one


def sampler_over_buffers(batches):
    """A SymmetricSampler over an offline and an online torchrl buffer holding the same transitions."""
    data = torch.cat(batches)
    data = data.update({("next", "truncated"): data["next", "done"], ("next", "success"): data["next", "done"]})
    online = make_online_buffer(len(data))
    online.extend(data)
    return SymmetricSampler(make_offline_buffer(data, batch_size=B), online, batch_size=B, offline_ratio=0.5)


def loop_update(batches):
    """The same update with 10 ``nn.Sequential`` critics in a Python loop, one (foreach) Adam."""
    torch.manual_seed(0)

    def critic():
        return nn.Sequential(nn.Linear(OBS + ACT, H), nn.LayerNorm(H), nn.ReLU(), nn.Linear(H, H), nn.LayerNorm(H),
                             nn.ReLU(), nn.Linear(H, 1))

    critics = nn.ModuleList(critic() for _ in range(E))
    targets = deepcopy(critics).requires_grad_(False)
    actor = make_actor(OBS, ACT).module[0].module  # robozoo's TanhGaussianNet, called directly
    log_alpha = nn.Parameter(torch.zeros(()))
    c_opt, a_opt, t_opt = (torch.optim.Adam(p, lr=LR) for p in (critics.parameters(), actor.parameters(), [log_alpha]))
    t_params, c_params = list(targets.parameters()), list(critics.parameters())
    sample = cycler(batches)

    def update():
        for _ in range(G):
            td = sample()
            with torch.no_grad():
                a2, logp2 = tanh_normal_sample(*actor(td["next", "observation"]))
                sa2 = torch.cat([td["next", "observation"], a2], -1)
                next_q = torch.stack([targets[int(i)](sa2) for i in torch.randperm(E)[:Z]]).min(0).values
                y = td["next", "reward"] + GAMMA * (~td["next", "terminated"]) * (next_q - log_alpha.exp() * logp2)
            sa = torch.cat([td["observation"], td["action"]], -1)
            loss = sum((c(sa) - y).square().mean() for c in critics) / E
            c_opt.zero_grad(set_to_none=True)
            loss.backward()
            c_opt.step()
            torch._foreach_lerp_(t_params, c_params, TAU)
        a, logp = tanh_normal_sample(*actor(td["observation"]))
        sa = torch.cat([td["observation"], a], -1)
        actor_loss = (log_alpha.exp().detach() * logp - torch.stack([c(sa) for c in critics]).mean(0)).mean()
        a_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        a_opt.step()
        alpha_loss = log_alpha.exp() * (-logp.detach().mean() + ACT / 2)
        t_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        t_opt.step()

    return update


def redq_update(batches):
    """torchrl's REDQLoss (its own networks at the same sizes, LayerNorm critics, l2 loss) + SoftUpdate + Adam."""
    from tensordict.nn import TensorDictModule
    from torchrl.data import Bounded
    from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import REDQLoss, SoftUpdate

    torch.manual_seed(0)
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
    net = nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[H, H], activation_class=nn.ReLU),
                        NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
                               in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal)

    class Q(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = MLP(in_features=OBS + ACT, out_features=1, num_cells=[H, H], activation_class=nn.ReLU,
                           norm_class=nn.LayerNorm, norm_kwargs={"normalized_shape": H})

        def forward(self, observation, action):
            return self.net(torch.cat([observation, action], -1))

    loss = REDQLoss(actor, ValueOperator(Q(), in_keys=["observation", "action"]), num_qvalue_nets=E,
                    sub_sample_len=Z, loss_function="l2")
    loss.make_value_estimator(gamma=GAMMA)
    target = SoftUpdate(loss, tau=TAU)
    opt = torch.optim.Adam(loss.parameters(), lr=LR)
    sample = cycler(batches)

    def update():  # one REDQ update = one critic step (with its actor and alpha parts)
        out = loss(sample())
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        target.step()

    return update


# -- timing -----------------------------------------------------------------------------------------

def _untuned_worker(conn, threads: int) -> None:
    """Child process: robozoo's eager update with glibc's default malloc settings, timed on request.

    (Undoing ``mallopt`` in-process is not a fair A/B: the heap the tuned runs left behind keeps
    serving big blocks without page faults.)
    """
    torch.set_num_threads(threads)
    update = robozoo_update(make_batches(2 * G))
    update()
    while (reps := conn.recv()) > 0:
        best = float("inf")
        for _ in range(reps):
            t = time.perf_counter()
            update()
            best = min(best, time.perf_counter() - t)
        conn.send(best)


class Untuned:
    """Runs :func:`_untuned_worker` in a spawned process; ``time(reps)`` returns its best update time."""

    def __init__(self, threads: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_untuned_worker, args=(child, threads), daemon=True)
        self.proc.start()

    def time(self, reps: int) -> float:
        self.conn.send(reps)
        return self.conn.recv()

    def close(self) -> None:
        self.conn.send(0)
        self.proc.join(timeout=30)


def matmul_rate() -> float:
    best = 0.0
    for n in (1024, 2048):
        a, b = torch.randn(n, n), torch.randn(n, n)
        a @ b
        for _ in range(3):
            t = time.perf_counter()
            a @ b
            best = max(best, 2 * n**3 / (time.perf_counter() - t) / 1e9)
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--updates", type=int, default=2, help="updates per variant per round")
    p.add_argument("--no-compile", action="store_true", help="skip the torch.compile variant (its warm-up is ~20 s)")
    p.add_argument("--quick", action="store_true", help="only robozoo (eager) and the matmul peak")
    args = p.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(args.threads)
    tune_malloc()
    batches = make_batches(2 * G)
    variants = {"robozoo_eager": robozoo_update(batches)}
    if not args.quick:
        variants |= {"robozoo_foreach_adam": robozoo_update(batches, adam_impl="foreach"),
                     "robozoo_1thread": robozoo_update(batches),
                     "robozoo_with_sampler": robozoo_update(batches, sampler=sampler_over_buffers(batches)),
                     "loop": loop_update(batches), "torchrl_redq": redq_update(batches)}
    compile_s = None
    if not args.quick and not args.no_compile:
        t = time.perf_counter()
        variants["robozoo_compiled"] = robozoo_update(batches, compile=True)
        variants["robozoo_compiled"]()
        compile_s = time.perf_counter() - t
        variants["robozoo_compiled_with_sampler"] = robozoo_update(batches, compile=True, sampler=sampler_over_buffers(batches))
    split = None if args.quick else time_split(batches, sampler_over_buffers(batches))
    best_split: dict[str, float] = {}
    untuned = None if args.quick else Untuned(args.threads)
    steps = {k: 1 if k == "torchrl_redq" else G for k in variants}
    best = {k: float("inf") for k in variants}
    best_untuned = float("inf")
    peak = 0.0
    load0 = os.getloadavg()[0]
    for f in variants.values():  # warm-up
        f()
    for _ in range(args.rounds):
        peak = max(peak, matmul_rate())
        if untuned is not None:
            best_untuned = min(best_untuned, untuned.time(args.updates))
        if split is not None:
            for _ in range(args.updates):
                for part, sec in split().items():
                    best_split[part] = min(best_split.get(part, float("inf")), sec)
        for name, f in variants.items():
            if name == "robozoo_1thread":
                torch.set_num_threads(1)
            reps = args.updates if steps[name] > 1 else args.updates * G  # REDQ: as many critic steps as the others
            for _ in range(reps):
                t = time.perf_counter()
                f()
                best[name] = min(best[name], time.perf_counter() - t)
            torch.set_num_threads(args.threads)
    if untuned is not None:
        untuned.close()
    rate = {k: steps[k] / best[k] for k in variants}
    fl = flops()
    headline = next(k for k in ("robozoo_compiled_with_sampler", "robozoo_with_sampler", "robozoo_eager") if k in rate)
    free = "robozoo_compiled" if "robozoo_compiled" in rate else "robozoo_eager"
    out = {
        "robozoo_steps_per_s": round(rate[headline], 1),
        "robozoo_sampler_free_steps_per_s": round(rate[free], 1),
        "vs_torchrl_redq": round(rate[headline] / rate["torchrl_redq"], 2) if "torchrl_redq" in rate else None,
        "loop_steps_per_s": round(rate["loop"], 1) if "loop" in rate else None,
        "torchrl_redq_steps_per_s": round(rate["torchrl_redq"], 1) if "torchrl_redq" in rate else None,
        "matmul_gflops": round(peak, 1),
        "update_gflop": round(fl["update_gflop"], 4),
        "roofline_fraction": round(rate[headline] * fl["update_gflop"] / peak, 3),
        "robozoo_config": headline,
    }
    for k in variants:
        if k not in ("loop", "torchrl_redq"):
            out[f"{k}_steps_per_s"] = round(rate[k], 1)
    if untuned is not None:
        out["robozoo_no_malloc_tune_steps_per_s"] = round(G / best_untuned, 1)
    out["robozoo_eager_roofline_fraction"] = round(rate["robozoo_eager"] * fl["update_gflop"] / peak, 3)
    if compile_s is not None:
        out["compile_warmup_s"] = round(compile_s, 1)
    if best_split:
        out["split_ms_per_critic_step"] = {k: round(1e3 * v, 3) for k, v in best_split.items()}
        out["sampling_fraction"] = round(best_split["sample"] / sum(best_split.values()), 3)
    out |= {"update_gflop_issue_rule": round(fl["update_gflop_issue_rule"], 4), "threads": args.threads,
            "rounds": args.rounds, "loadavg_1min_before_after": [round(load0, 2), round(os.getloadavg()[0], 2)],
            "torch": torch.__version__, "E": E, "Z": Z, "B": B, "hidden": [H, H], "obs": OBS, "act": ACT, "G": G}
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
