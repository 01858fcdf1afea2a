#!/usr/bin/env python3
"""Before/after CPU of the agent's learning step, measured in one process: the agent
before its fast paths (the file of commit 0ab5e00, whose jitted functions were `act`,
`pick`, `target_proto`, `critic_step_*` and `actor_step`) against this one, their steps
alternating in blocks so both see the same machine load. A step is everything the agent
does per env step but the env step itself: acting (actor, noise, NearestActions, Q1's
pick), sampling and moving the batch, the target proto-actions and their NearestActions,
the critic step and every second step the actor step. Hopper-v5's sizes (11
observations, 3 actions), batch 256, two 256-unit layers, a 73-point uniform set
(embedded), K = 8; random transitions (the cost does not depend on them).

    git show 0ab5e00:clients/python/agents/wolpertinger_td3.py > /tmp/previous.py
    python bench_before_after.py --previous /tmp/previous.py --arm uniform --blocks 12
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import wolpertinger_td3 as new  # noqa: E402  (sets the one-thread XLA flags before jax loads)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402
from adaspace.embedded import Session  # noqa: E402

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("--previous", type=Path, required=True, help="the agent file before the fast paths (commit 0ab5e00)")
p.add_argument("--arm", choices=["uniform", "continuous"], default="uniform")
p.add_argument("--blocks", type=int, default=12)
p.add_argument("--block-steps", type=int, default=20)
cli = p.parse_args()
spec = importlib.util.spec_from_file_location("previous_agent", cli.previous)
old = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
spec.loader.exec_module(old)  # type: ignore[union-attr]
O, N, B, K = 11, 3, 256, 8
low, high = -np.ones(N), np.ones(N)
args = new.parse_args([])
sess = Session(low, high, 73, adaptation="off")
rng = np.random.default_rng(0)
rows = [(rng.normal(size=O), rng.normal(size=O), rng.uniform(-1, 1, N), float(rng.normal()), False) for _ in range(5000)]



def setup(mod):
    nets = mod.Nets(O, N, 256, low, high)
    opt = optax.adam(3e-4)
    fns = mod.make_functions(nets, args, opt)
    state = mod.initial_state(nets, opt, 0)
    rb = mod.ReplayBuffer(5000, O, N)
    for r in rows:
        rb.add(*r)
    return nets, fns, state, rb



def old_step(ctx, step, obs):
    nets, fns, st, rb, key = ctx["v"]
    proto = np.asarray(fns["act"](st["actor"], jnp.asarray(obs[None], dtype=jnp.float32)))[0]
    noisy = np.clip(proto + rng.normal(0, 0.1, N), low, high).astype(np.float32)
    cands = np.clip(sess.nearest(noisy, k=K, record=False).actions[0], low, high).astype(np.float32)
    a = cands[int(fns["pick"](st["critics"], jnp.asarray(obs[None], dtype=jnp.float32), jnp.asarray(cands[None]))[0])]
    b = {k: jnp.asarray(v) for k, v in rb.sample(rng, B).items()}
    key, sub = jax.random.split(key)
    tp = np.asarray(fns["target_proto"](st, b["next_obs"], sub))
    c = np.clip(sess.nearest(tp, k=K, record=False).actions, low, high).astype(np.float32)
    st, _ = fns["critic_step_wolpertinger"](st, b, jnp.asarray(c))
    if step % 2 == 0:
        st, _ = fns["actor_step"](st, b)
    ctx["v"] = (nets, fns, st, rb, key)
    return a


def new_step(ctx, step, obs):
    nets, fns, st, rb, key, host, hp = ctx["v"]
    proto = host.actor(hp["actor"], np.asarray(obs, np.float32)[None])[0]
    noisy = np.clip(proto + rng.normal(0, 0.1, N), low, high).astype(np.float32)
    cands = np.clip(sess.nearest(noisy, k=K, record=False).actions[0], low, high).astype(np.float32)
    a = cands[int(host.pick(hp["critics"], np.asarray(obs, np.float32)[None], cands[None])[0])]
    b = jax.device_put(rb.sample(rng, B))
    wa = step % 2 == 0
    tp, key = fns["target_proto"](st["actor_target"], b, key)
    c = np.clip(sess.nearest(np.asarray(tp), k=K, record=False).actions, low, high).astype(np.float32)
    st, _ = fns["learn_wolpertinger"](st, b, c, wa)
    if wa:
        hp["actor"] = new.HostNets.host_params(st["actor"])
    hp["critics"] = new.HostNets.host_params(st["critics"])
    ctx["v"] = (nets, fns, st, rb, key, host, hp)
    return a


def old_step_c(ctx, step, obs):
    nets, fns, st, rb, key = ctx["v"]
    proto = np.asarray(fns["act"](st["actor"], jnp.asarray(obs[None], dtype=jnp.float32)))[0]
    a = np.clip(proto + rng.normal(0, 0.1, N), low, high).astype(np.float32)
    b = {k: jnp.asarray(v) for k, v in rb.sample(rng, B).items()}
    key, sub = jax.random.split(key)
    st, _ = fns["critic_step_continuous"](st, b, sub)
    if step % 2 == 0:
        st, _ = fns["actor_step"](st, b)
    ctx["v"] = (nets, fns, st, rb, key)
    return a


def new_step_c(ctx, step, obs):
    nets, fns, st, rb, key, host, hp = ctx["v"]
    proto = host.actor(hp["actor"], np.asarray(obs, np.float32)[None])[0]
    a = np.clip(proto + rng.normal(0, 0.1, N), low, high).astype(np.float32)
    b = jax.device_put(rb.sample(rng, B))
    wa = step % 2 == 0
    st, key, _ = fns["learn_continuous"](st, b, key, wa)
    if wa:
        hp["actor"] = new.HostNets.host_params(st["actor"])
    ctx["v"] = (nets, fns, st, rb, key, host, hp)
    return a

if cli.arm == "continuous":
    old_step, new_step = old_step_c, new_step_c
o = setup(old)
n = setup(new)
ctx_old = {"v": (*o, jax.random.PRNGKey(1))}
ctx_new = {"v": (*n, jax.random.PRNGKey(1), new.HostNets(n[0]), new.HostNets.host_params({"actor": n[2]["actor"], "critics": n[2]["critics"]}))}
obs = rng.normal(size=O)
for s in range(4):  # compile both
    old_step(ctx_old, s, obs)
    new_step(ctx_new, s, obs)
jax.block_until_ready(ctx_old["v"][2])
jax.block_until_ready(ctx_new["v"][2])
blocks, per = cli.blocks, cli.block_steps
t = {"previous": [], "current": []}
for r in range(blocks):
    pair = [("previous", old_step, ctx_old), ("current", new_step, ctx_new)]
    for name, fn, ctx in pair if r % 2 == 0 else pair[::-1]:
        c = time.process_time()
        for s in range(per):
            fn(ctx, s, obs)
        jax.block_until_ready(ctx["v"][2])
        t[name].append(1e3 * (time.process_time() - c) / per)
m, b = np.median(t["previous"]), np.median(t["current"])
print(f"{cli.arm}: CPU ms per step without the env step (median of {blocks} blocks of {per}, alternating): previous {m:.2f}, current {b:.2f}, ratio {m / b:.2f}")
print("previous blocks:", " ".join(f"{x:.1f}" for x in t["previous"]))
print("current blocks: ", " ".join(f"{x:.1f}" for x in t["current"]))
