#!/usr/bin/env python3
"""Times the learning of one env step (a twin-critic step, and every second step the actor
step with the soft target updates; batch 256, two 256-unit hidden layers, Hopper-v5's
sizes: 11 observations, 3 actions) with the agent's own jitted functions, continuous and
Wolpertinger (K candidates per target; the K-nearest search itself is not included).

Reports CPU time per learning step (process time: what it costs, whatever else the
shared machine runs) and wall time (what a run sees under the current load).

    python bench_update.py --updates 1000 --k 8 59
"""

from __future__ import annotations

import argparse
import time

import wolpertinger_td3 as agent  # sets the one-thread XLA flags before jax loads
import jax
import numpy as np
import optax


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--updates", type=int, default=2000)
    p.add_argument("--obs-dim", type=int, default=11)
    p.add_argument("--act-dim", type=int, default=3)
    p.add_argument("--k", type=int, nargs="+", default=[8], help="candidates per target (several: one Wolpertinger line each)")
    a = p.parse_args()
    args = agent.parse_args([])
    low, high = -np.ones(a.act_dim), np.ones(a.act_dim)
    nets = agent.Nets(a.obs_dim, a.act_dim, args.hidden, low, high)
    opt = optax.adam(args.lr)
    fns = agent.make_functions(nets, args, opt)
    rng = np.random.default_rng(0)
    B = args.batch_size
    rb = agent.ReplayBuffer(B, a.obs_dim, a.act_dim)
    for _ in range(B):
        rb.add(rng.normal(size=a.obs_dim), rng.normal(size=a.obs_dim), rng.uniform(-1, 1, a.act_dim), float(rng.normal()), False)
    batch = jax.device_put(rb.sample(rng, B))
    for name, k in [("continuous", 0)] + [("wolpertinger", k) for k in a.k]:
        cands = rng.uniform(-1, 1, (B, max(k, 1), a.act_dim)).astype(np.float32)
        state = agent.initial_state(nets, opt, 0)
        key = jax.random.PRNGKey(0)

        def one(state: dict) -> dict:
            # A critic step and an actor step: the learning of two env steps, of which
            # one has the actor step (--policy-frequency 2), counted as one update.
            nonlocal key
            for with_actor in (False, True):
                if name == "continuous":
                    state, key, _ = fns["learn_continuous"](state, batch, key, with_actor)
                else:
                    tp, key = fns["target_proto"](state["actor_target"], batch, key)
                    np.asarray(tp)  # to the host, where the K-nearest search runs
                    state, _ = fns["learn_wolpertinger"](state, batch, cands, with_actor)
            return state

        state = one(state)
        jax.block_until_ready(state)
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(a.updates):
            state = one(state)
        jax.block_until_ready(state)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        extra = f", K={k}" if name == "wolpertinger" else ""
        n = 2 * a.updates
        print(f"jax {jax.__version__} {name}{extra}: {1e3 * cpu / n:.2f} ms CPU, {1e3 * wall / n:.2f} ms wall per learning step (critic step + half an actor step)")


if __name__ == "__main__":
    main()
