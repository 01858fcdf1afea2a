#!/usr/bin/env python3
"""Times one TD3 update (twin-critic step + actor step with soft target updates; batch
256, two 256-unit hidden layers, Hopper-v5's sizes: 11 observations, 3 actions) with the
agent's own jitted functions, continuous and Wolpertinger (K candidates per target).

Reports CPU time per update (process time: what the update costs, whatever else the
shared machine runs) and wall time (what a run sees under the current load).

    python bench_update.py --updates 2000 --k 8
"""

from __future__ import annotations

import argparse
import time

import wolpertinger_td3 as agent  # sets the one-thread XLA flags before jax loads
import jax
import jax.numpy as jnp
import numpy as np
import optax


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--updates", type=int, default=2000)
    p.add_argument("--obs-dim", type=int, default=11)
    p.add_argument("--act-dim", type=int, default=3)
    p.add_argument("--k", type=int, default=8)
    a = p.parse_args()
    args = agent.parse_args([])
    low, high = -np.ones(a.act_dim), np.ones(a.act_dim)
    nets = agent.Nets(a.obs_dim, a.act_dim, args.hidden, low, high)
    opt = optax.adam(args.lr)
    fns = agent.make_functions(nets, args, opt)
    rng = np.random.default_rng(0)
    B = args.batch_size
    batch = {
        "obs": jnp.asarray(rng.normal(size=(B, a.obs_dim)), jnp.float32),
        "next_obs": jnp.asarray(rng.normal(size=(B, a.obs_dim)), jnp.float32),
        "actions": jnp.asarray(rng.uniform(-1, 1, (B, a.act_dim)), jnp.float32),
        "rewards": jnp.asarray(rng.normal(size=B), jnp.float32),
        "terminations": jnp.zeros(B, jnp.float32),
    }
    cands = jnp.asarray(rng.uniform(-1, 1, (B, a.k, a.act_dim)), jnp.float32)
    key = jax.random.PRNGKey(0)
    for name in ("continuous", "wolpertinger"):
        state = agent.initial_state(nets, opt, 0)

        def one(state: dict) -> dict:
            if name == "continuous":
                state, _ = fns["critic_step_continuous"](state, batch, key)
            else:
                np.asarray(fns["target_proto"](state, batch["next_obs"], key))
                state, _ = fns["critic_step_wolpertinger"](state, batch, cands)
            state, _ = fns["actor_step"](state, batch)
            return state

        state = one(state)
        jax.block_until_ready(state)
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(a.updates):
            state = one(state)
        jax.block_until_ready(state)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        extra = f", K={a.k}" if name == "wolpertinger" else ""
        print(f"jax {jax.__version__} {name}{extra}: {1e3 * cpu / a.updates:.2f} ms CPU, {1e3 * wall / a.updates:.2f} ms wall per critic+actor update")


if __name__ == "__main__":
    main()
