#!/usr/bin/env python3
"""Wolpertinger-TD3 over adaspace: one file, in the CleanRL manner, to read and copy.

An actor-critic for continuous-action gymnasium tasks (MuJoCo's Hopper-v5,
HalfCheetah-v5, ...) that acts on a DISCRETE action set served by adaspace:

    actor(s) -> proto-action a^ (+ exploration noise)
             -> the K nearest discrete actions of the set (adaspace NearestActions)
             -> the critic Q1(s, a_i) picks the best of the K; the env executes it.

Arms (`--arm`), all with the same networks and hyperparameters:

- `continuous`: plain TD3 (Fujimoto et al. 2018, CleanRL's hyperparameters): the ceiling.
- `uniform`:    Wolpertinger on a fixed uniform set of `--size` points (an adaspace
                session with adaptation `off`: its initial tree, exactly uniform when
                `--size` is a full-tree size, see `full_tree_sizes`).
- `adaptive`:   Wolpertinger on a set of the same size that adapts during training
                (README "When does adapting pay": one tree update per adaptation, a
                coverage floor one level below the initial tree, held-out validation on).
- `snap`:       continuous TD3 acting through `adaspace.gym.SnapToActionSet` (the
                wrapper path): the actor's action is snapped to the nearest point of an
                adaptive set and the replay buffer stores the executed action.

The Wolpertinger target (Dulac-Arnold et al. 2015, with TD3's two critics and target
policy smoothing), exactly as `critic_step` computes it for a batch (s, a, r, s', d):

    a^' = clip(actor_target(s') + clip(N(0, 0.2 * scale), +-0.5 * scale), low, high)
    C'  = the K nearest actions of the current set to a^'          (record=False)
    y   = r + gamma * (1 - d) * max_{c in C'} min(Q1_target(s', c), Q2_target(s', c))
    critic loss = MSE(Q1(s, a), y) + MSE(Q2(s, a), y), a = the EXECUTED discrete action

The actor is trained as in TD3 on the proto-action, through the critic's gradient:
maximise Q1(s, actor(s)) every `--policy-frequency` critic steps, with soft target
updates (tau). The max over candidates replaces TD3's single smoothed target action; a
set of K = 1 gives TD3 on the snapped target action.

Adaptation (arms adaptive and snap): the agent collects the proto-actions it queries
while acting after the random warm-up (noise-free actor outputs for Wolpertinger, the
actions handed to the wrapper for snap), and every `--adapt-every` env steps records them
into the session with one batched NearestActions call (record=True) and calls Adapt with
one tree update. The session's policy is `manual` so adaptation happens at exactly these
steps, in the agent's own thread: a run is reproducible and its checkpoint holds every
sample not yet adapted to (the session's buffer is empty right after an Adapt).

Deep-learning library: JAX on CPU (plain jax + optax, no flax). Measured on the 2-core
machine this was written on (batch 256, two 256-unit layers, critic + actor step):
see `clients/python/agents/README.md` for the numbers and why not torch. XLA is pinned to
one thread per run (XLA_FLAGS below) so two runs share two cores predictably.

Runs are resumable: rerunning the same command continues from the last checkpoint
(`--checkpoint-every` env steps, written at the next episode end: network parameters,
optimizer states, replay buffer, RNG states, env step count, the session's set, the
pending adaptation samples; CSV rows past the checkpoint are dropped and redone). A run
directory holds `episodes.csv`, `evals.csv`, `adapt.csv`, `meta.json`,
`learning_curve.png` and `checkpoint/`. `--fresh` starts over.

    python wolpertinger_td3.py --env-id Hopper-v5 --arm adaptive --size 73 --seed 0 \\
        --run-dir runs/hopper/adaptive-73/s0
"""

from __future__ import annotations

import os

# One XLA thread per run: set before jax is imported. Two runs then share two cores
# predictably instead of each spawning a pool that fights the other.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Dict, List, Optional, Tuple  # noqa: E402

import gymnasium as gym  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

ARMS = ("continuous", "uniform", "adaptive", "snap")
# Options that may differ between a run and its resumption (everything else must match).
RESUMABLE_CHANGES = {"total_steps", "stop_after", "progress_every", "plot", "fresh", "server", "run_dir", "profile"}


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env-id", default="Hopper-v5")
    p.add_argument("--arm", choices=ARMS, default="adaptive")
    p.add_argument("--size", type=int, default=73, help="discrete actions in the set (arms uniform, adaptive, snap)")
    p.add_argument("--k", type=int, default=None, help="candidates per proto-action; default ceil(k-fraction * size)")
    p.add_argument("--k-fraction", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-steps", type=int, default=200_000)
    p.add_argument("--learning-starts", type=int, default=25_000, help="uniform random actions before learning")
    p.add_argument("--buffer-size", type=int, default=1_000_000)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", type=int, default=256, help="units in each of the two hidden layers")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--tau", type=float, default=0.005)
    p.add_argument("--policy-noise", type=float, default=0.2, help="target smoothing noise, times the action scale")
    p.add_argument("--noise-clip", type=float, default=0.5)
    p.add_argument("--exploration-noise", type=float, default=0.1)
    p.add_argument("--policy-frequency", type=int, default=2)
    p.add_argument("--adapt-every", type=int, default=5_000, help="env steps between adaptations")
    p.add_argument("--max-iterations", type=int, default=1, help="tree updates per adaptation")
    p.add_argument("--min-level", type=int, default=None, help="coverage floor; default one level below the initial tree")
    p.add_argument("--refine-steps", type=int, default=None, help="refinement steps per adaptation (default: adaspace's, 1; 0 = lattice points, as the committed MuJoCo runs)")
    p.add_argument("--eval-every", type=int, default=5_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--checkpoint-every", type=int, default=5_000)
    p.add_argument("--progress-every", type=int, default=1_000)
    p.add_argument("--run-dir", default=None, help="default runs/<env>/<arm>-<size>/s<seed>")
    p.add_argument("--server", default=None, help="adaspace server address (default: embedded mode)")
    p.add_argument("--fresh", action="store_true", help="delete the run directory and start over")
    p.add_argument("--stop-after", type=int, default=None, help="exit after the first checkpoint at or past this step")
    p.add_argument("--plot", action=argparse.BooleanOptionalAction, default=True, help="write learning_curve.png")
    p.add_argument(
        "--profile", action="store_true",
        help="print CPU ms per step of each part of a step at every progress line (waits for each jitted call, so a little slower)",
    )
    args = p.parse_args(argv)
    if args.k is None:
        args.k = max(1, math.ceil(args.k_fraction * args.size))
    if args.run_dir is None:
        label = "continuous" if args.arm == "continuous" else f"{args.arm}-{args.size}"
        args.run_dir = f"runs/{args.env_id}/{label}/s{args.seed}"
    return args


# ---------------------------------------------------------------------------------------
# The discrete set: tree sizes and sessions


def full_tree_sizes(dims: int, max_points: int = 10**7) -> List[int]:
    """Sizes at which adaspace's initial tree is a full tree of levels 0..L, i.e. every
    cell centre of every level up to L: (2^(n(L+1)) - 1) / (2^n - 1). 3-D: 1, 9, 73, 585,
    4681; 6-D: 1, 65, 4161. Other sizes fill the last level partially (not uniform)."""
    sizes, level = [], 0
    while True:
        s = (2 ** (dims * (level + 1)) - 1) // (2**dims - 1)
        if s > max_points:
            return sizes
        sizes.append(s)
        level += 1


def initial_depth(dims: int, size: int) -> int:
    """The deepest full level of the initial tree of `size` points."""
    return max(0, sum(1 for s in full_tree_sizes(dims, size) if s <= size) - 1)


def make_session(args: argparse.Namespace, low: np.ndarray, high: np.ndarray, path: Path, resume: bool) -> Any:
    """The run's adaspace session: embedded (a file in the run directory, restored from the
    checkpoint on resume) or on `--server` (a named session, reopened on resume)."""
    adaptive = args.arm in ("adaptive", "snap")
    policy: Dict[str, Any] = dict(adaptation="manual" if adaptive else "off", max_iterations=args.max_iterations)
    if adaptive:
        policy["min_level"] = args.min_level
        if args.refine_steps is not None:  # unset: not passed, so older adaspace builds run too
            policy["refine_steps"] = args.refine_steps
    if args.server is None:
        from adaspace.embedded import Session

        if resume and path.exists():
            return Session.open(path)
        if path.exists():
            path.unlink()
        return Session(low, high, args.size, path=path, **policy)
    import adaspace

    client = adaspace.Client(args.server, timeout=60)
    name = f"wolpertinger-{args.env_id}-{args.arm}-{args.size}-s{args.seed}"
    for info in client.list_sessions():
        if info.name == name:
            if resume:
                # The server's set is where the last run left it (possibly past the
                # checkpoint): a resumed server run is not bit-for-bit an uninterrupted one.
                return client.session(info.id)
            client.delete(info.id)
    return client.create_session(low, high, args.size, name=name, **policy)


# ---------------------------------------------------------------------------------------
# Networks: plain jax MLPs (torch.nn.Linear's default initialisation)


def init_mlp(key: jax.Array, sizes: List[int]) -> List[Tuple[jax.Array, jax.Array]]:
    params = []
    for m, n in zip(sizes[:-1], sizes[1:]):
        key, kw, kb = jax.random.split(key, 3)
        lim = 1.0 / math.sqrt(m)
        params.append((jax.random.uniform(kw, (m, n), minval=-lim, maxval=lim), jax.random.uniform(kb, (n,), minval=-lim, maxval=lim)))
    return params


def mlp(params: Any, x: jax.Array) -> jax.Array:
    for w, b in params[:-1]:
        x = jax.nn.relu(x @ w + b)
    w, b = params[-1]
    return x @ w + b


def critic_index(critics: Any, i: int) -> Any:
    """Critic `i` of the twin critics (their parameters are stacked on a leading axis of 2)."""
    return jax.tree_util.tree_map(lambda p: p[i], critics)


class Nets:
    """Actor (tanh, scaled to the box) and twin critics (stacked on a leading axis of 2)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, low: np.ndarray, high: np.ndarray):
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, hidden
        self.scale = jnp.asarray((high - low) / 2.0, dtype=jnp.float32)
        self.bias = jnp.asarray((high + low) / 2.0, dtype=jnp.float32)
        self.low = jnp.asarray(low, dtype=jnp.float32)
        self.high = jnp.asarray(high, dtype=jnp.float32)

    def init(self, key: jax.Array) -> Tuple[Any, Any]:
        ka, kq = jax.random.split(key)
        actor = init_mlp(ka, [self.obs_dim, self.hidden, self.hidden, self.act_dim])
        critics = jax.vmap(lambda k: init_mlp(k, [self.obs_dim + self.act_dim, self.hidden, self.hidden, 1]))(jax.random.split(kq, 2))
        return actor, critics

    def actor(self, params: Any, obs: jax.Array) -> jax.Array:
        return jnp.tanh(mlp(params, obs)) * self.scale + self.bias

    def q(self, critics: Any, obs: jax.Array, act: jax.Array) -> jax.Array:
        """Both critics: (2, ...) for obs (..., obs_dim) and act (..., act_dim). Each critic
        is one plain 2-D MLP over the flattened leading axes: XLA's CPU matmuls run a
        little faster that way than as one batched matmul over the stacked pair (same
        products and sums)."""
        x = jnp.concatenate([obs, act], axis=-1)
        flat = x.reshape(-1, x.shape[-1])
        return jnp.stack([mlp(critic_index(critics, i), flat)[:, 0].reshape(x.shape[:-1]) for i in range(2)])

    def q1(self, critics: Any, obs: jax.Array, act: jax.Array) -> jax.Array:
        """The first critic alone (the actor's objective)."""
        return mlp(critic_index(critics, 0), jnp.concatenate([obs, act], axis=-1))[..., 0]


class HostNets:
    """The acting half of the networks in numpy, on the host: the actor's forward pass and
    Q1's choice among the K candidates for a handful of observations (one env step, or
    the evaluation's batch of episodes). The same maths as `Nets.actor` and `Nets.q1`;
    numpy's float32 matmuls sum in another order than XLA's, so outputs differ at float
    rounding (about 1e-7 relative). XLA's CPU runtime spends about 0.1 ms of CPU per
    jitted call on these tiny shapes (a 1 x 256 x 256 matmul) where numpy needs a few
    microseconds, and acting is two such calls every env step."""

    def __init__(self, nets: Nets):
        self.scale, self.bias = np.asarray(nets.scale), np.asarray(nets.bias)

    @staticmethod
    def host_params(params: Any) -> Any:
        # Zero-copy read-only views of the (CPU) device buffers: nothing is copied.
        return jax.tree_util.tree_map(np.asarray, params)

    @staticmethod
    def mlp(params: Any, x: np.ndarray) -> np.ndarray:
        for w, b in params[:-1]:
            x = np.maximum(x @ w + b, np.float32(0.0))
        w, b = params[-1]
        return x @ w + b

    def actor(self, actor: Any, obs: np.ndarray) -> np.ndarray:
        """Proto-actions (B, n) for observations (B, obs_dim)."""
        return np.tanh(self.mlp(actor, obs)) * self.scale + self.bias

    def pick(self, critics: Any, obs: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Index of the best of each row's K candidates (B, K, n) by Q1 (the acting critic)."""
        b, k = candidates.shape[:2]
        first = [(w[0], bias[0]) for w, bias in critics]
        x = np.concatenate([np.broadcast_to(obs[:, None, :], (b, k, obs.shape[1])), candidates], axis=-1).reshape(b * k, -1)
        return self.mlp(first, x)[:, 0].reshape(b, k).argmax(axis=1)


def batch_layout(obs_dim: int, act_dim: int) -> Dict[str, slice]:
    """Columns of a replay row (one float32 row per transition, so a batch is one gather
    on the host and one transfer to the device)."""
    o, n = obs_dim, act_dim
    return {
        "obs": slice(0, o),
        "next_obs": slice(o, 2 * o),
        "actions": slice(2 * o, 2 * o + n),
        "rewards": slice(2 * o + n, 2 * o + n + 1),
        "terminations": slice(2 * o + n + 1, 2 * o + n + 2),
    }


def make_functions(nets: Nets, args: argparse.Namespace, opt: optax.GradientTransformation) -> Dict[str, Any]:
    """The jitted steps. `state` is a dict of pytrees (see `initial_state`); a batch is
    the replay buffer's packed rows (B, row width), unpacked inside the jitted code.

    One learning step is at most two jitted calls: `target_proto` (Wolpertinger only:
    its output goes to the host for the K-nearest search) and `learn_*`, which runs the
    critic step and, when `with_actor`, the actor step with the soft target updates
    after it, in one call (the same sequence as two calls). The PRNG key is split inside
    the jitted code (the same bits as `jax.random.split` outside it)."""
    layout = batch_layout(nets.obs_dim, nets.act_dim)

    def unpack(packed: jax.Array) -> Dict[str, jax.Array]:
        b = {k: packed[:, s] for k, s in layout.items()}
        b["rewards"], b["terminations"] = b["rewards"][:, 0], b["terminations"][:, 0]
        return b

    def smoothed_target_action(actor_target: Any, next_obs: jax.Array, key: jax.Array) -> jax.Array:
        noise = jnp.clip(jax.random.normal(key, (next_obs.shape[0], nets.act_dim)) * args.policy_noise, -args.noise_clip, args.noise_clip) * nets.scale
        return jnp.clip(nets.actor(actor_target, next_obs) + noise, nets.low, nets.high)

    def critic_update(state: Dict[str, Any], batch: Dict[str, jax.Array], next_q: jax.Array) -> Tuple[Dict[str, Any], Dict[str, jax.Array]]:
        y = batch["rewards"] + args.gamma * (1.0 - batch["terminations"]) * next_q
        y = jax.lax.stop_gradient(y)

        def loss_fn(critics: Any) -> Tuple[jax.Array, jax.Array]:
            q = nets.q(critics, batch["obs"], batch["actions"])
            return ((q - y[None]) ** 2).mean(axis=1).sum(), q.mean()

        (loss, qmean), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["critics"])
        updates, q_opt = opt.update(grads, state["q_opt"], state["critics"])
        state = dict(state, critics=optax.apply_updates(state["critics"], updates), q_opt=q_opt)
        return state, {"q_loss": loss, "q_mean": qmean}

    def actor_update(state: Dict[str, Any], batch: Dict[str, jax.Array]) -> Tuple[Dict[str, Any], Dict[str, jax.Array]]:
        def loss_fn(actor: Any) -> jax.Array:
            return -nets.q1(state["critics"], batch["obs"], nets.actor(actor, batch["obs"])).mean()

        loss, grads = jax.value_and_grad(loss_fn)(state["actor"])
        updates, actor_opt = opt.update(grads, state["actor_opt"], state["actor"])
        actor = optax.apply_updates(state["actor"], updates)
        soft = lambda t, s: jax.tree_util.tree_map(lambda a, b: (1 - args.tau) * a + args.tau * b, t, s)  # noqa: E731
        state = dict(
            state,
            actor=actor,
            actor_opt=actor_opt,
            actor_target=soft(state["actor_target"], actor),
            critics_target=soft(state["critics_target"], state["critics"]),
        )
        return state, {"actor_loss": loss}

    def then_actor(state: Dict[str, Any], batch: Dict[str, jax.Array], metrics: Dict[str, jax.Array], with_actor: bool) -> Any:
        if with_actor:
            state, more = actor_update(state, batch)
            metrics = dict(metrics, **more)
        return state, metrics

    @partial(jax.jit, static_argnums=3)
    def learn_continuous(state: Dict[str, Any], packed: jax.Array, key: jax.Array, with_actor: bool) -> Any:
        """TD3: critic step on the smoothed target action, then (with_actor) the actor step."""
        batch = unpack(packed)
        key, sub = jax.random.split(key)
        a_next = smoothed_target_action(state["actor_target"], batch["next_obs"], sub)
        next_q = nets.q(state["critics_target"], batch["next_obs"], a_next).min(axis=0)
        state, metrics = critic_update(state, batch, next_q)
        state, metrics = then_actor(state, batch, metrics, with_actor)
        return state, key, metrics

    @jax.jit
    def target_proto(actor_target: Any, packed: jax.Array, key: jax.Array) -> Tuple[jax.Array, jax.Array]:
        """The smoothed target proto-actions a^' of a batch, and the next key."""
        key, sub = jax.random.split(key)
        return smoothed_target_action(actor_target, unpack(packed)["next_obs"], sub), key

    @partial(jax.jit, static_argnums=3)
    def learn_wolpertinger(state: Dict[str, Any], packed: jax.Array, candidates: jax.Array, with_actor: bool) -> Any:
        """Wolpertinger critic step (candidates: (B, K, n), the K nearest set actions to
        each smoothed target proto-action), then (with_actor) the actor step."""
        batch = unpack(packed)
        obs = jnp.broadcast_to(batch["next_obs"][:, None, :], candidates.shape[:2] + batch["next_obs"].shape[1:])
        next_q = nets.q(state["critics_target"], obs, candidates).min(axis=0).max(axis=1)
        state, metrics = critic_update(state, batch, next_q)
        state, metrics = then_actor(state, batch, metrics, with_actor)
        return state, metrics

    return dict(learn_continuous=learn_continuous, target_proto=target_proto, learn_wolpertinger=learn_wolpertinger, unpack=unpack)


def initial_state(nets: Nets, opt: optax.GradientTransformation, seed: int) -> Dict[str, Any]:
    actor, critics = nets.init(jax.random.PRNGKey(seed))
    return dict(
        actor=actor,
        critics=critics,
        actor_target=jax.tree_util.tree_map(jnp.copy, actor),
        critics_target=jax.tree_util.tree_map(jnp.copy, critics),
        actor_opt=opt.init(actor),
        q_opt=opt.init(critics),
    )


# ---------------------------------------------------------------------------------------
# Replay buffer, logs, checkpoints


class ReplayBuffer:
    """Transitions as packed float32 rows (`batch_layout`): a batch is one gather and one
    transfer. `data` holds a column view per field; saved and loaded per field."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.layout = batch_layout(obs_dim, act_dim)
        self.rows = np.zeros((capacity, self.layout["terminations"].stop), np.float32)
        self.data = {k: self.rows[:, s] if k not in ("rewards", "terminations") else self.rows[:, s.start] for k, s in self.layout.items()}

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: float, terminated: bool) -> None:
        i = self.pos
        d = self.data
        d["obs"][i], d["next_obs"][i], d["actions"][i], d["rewards"][i], d["terminations"][i] = obs, next_obs, action, reward, terminated
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        """(batch, row width) rows drawn uniformly with replacement."""
        idx = rng.integers(0, self.size, size=batch)
        return self.rows[idx]

    def save(self, path: Path) -> None:
        np.savez(path, size=self.size, pos=self.pos, **{k: v[: self.size] for k, v in self.data.items()})

    def load(self, path: Path) -> None:
        with np.load(path) as z:
            self.size, self.pos = int(z["size"]), int(z["pos"])
            for k, v in self.data.items():
                v[: self.size] = z[k]


class CsvLog:
    """An append-only CSV; on resume, rows past the checkpoint's step are dropped (the run
    redoes them)."""

    def __init__(self, path: Path, fields: List[str], resume_step: Optional[int]):
        self.path, self.fields = path, fields
        rows: List[Dict[str, str]] = []
        if resume_step is not None and path.exists():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["global_step"]) <= resume_step]
        self.file = open(path, "w", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=fields)
        self.writer.writeheader()
        self.writer.writerows(rows)
        self.file.flush()

    def write(self, **row: Any) -> None:
        self.writer.writerow(row)
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def save_checkpoint(run_dir: Path, state: Dict[str, Any], rb: ReplayBuffer, extra: Dict[str, Any], session_file: Optional[Path]) -> None:
    """Written whole into checkpoint.tmp, then swapped in by renames: a run killed at any
    moment leaves either the old checkpoint or the new one."""
    tmp, final, old = run_dir / "checkpoint.tmp", run_dir / "checkpoint", run_dir / "checkpoint.old"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    leaves = jax.tree_util.tree_leaves(state)
    np.savez(tmp / "state.npz", *[np.asarray(x) for x in leaves])
    rb.save(tmp / "replay.npz")
    np.save(tmp / "pending.npy", extra.pop("pending"))
    if session_file is not None and session_file.exists():
        shutil.copy2(session_file, tmp / "session.bin")
    (tmp / "progress.json").write_text(json.dumps(extra))
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(run_dir: Path, state: Dict[str, Any], rb: ReplayBuffer) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    ckpt = run_dir / "checkpoint"
    if not ckpt.exists() and (run_dir / "checkpoint.old").exists():  # killed between the two renames
        (run_dir / "checkpoint.old").rename(ckpt)
    with np.load(ckpt / "state.npz") as z:
        leaves = [jnp.asarray(z[f"arr_{i}"]) for i in range(len(z.files))]
    state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state), leaves)
    rb.load(ckpt / "replay.npz")
    extra = json.loads((ckpt / "progress.json").read_text())
    extra["pending"] = np.load(ckpt / "pending.npy")
    return state, extra


def write_plot(run_dir: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    with open(run_dir / "episodes.csv", newline="") as f:
        ep = [(int(r["global_step"]), float(r["return"])) for r in csv.DictReader(f)]
    if ep:
        ax.plot(*zip(*ep), ".", ms=2, alpha=0.3, label="training episodes")
    with open(run_dir / "evals.csv", newline="") as f:
        ev: Dict[int, List[float]] = {}
        for r in csv.DictReader(f):
            ev.setdefault(int(r["global_step"]), []).append(float(r["return"]))
    if ev:
        steps = sorted(ev)
        ax.plot(steps, [np.mean(ev[s]) for s in steps], "-o", ms=3, label="evaluation (mean)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(run_dir / "learning_curve.png", dpi=100)
    plt.close(fig)


class Sections:
    """`--profile`: CPU time of each part of the step. `mark(name, *arrays)` waits for
    `arrays` (jitted calls return before they finish) and charges the CPU time since the
    previous mark to `name`; off, it does nothing."""

    def __init__(self, enabled: bool):
        self.enabled, self.totals, self.last = enabled, {}, time.process_time()  # type: ignore[var-annotated]

    def mark(self, name: str, *arrays: Any) -> None:
        if self.enabled:
            jax.block_until_ready(arrays)
            now = time.process_time()
            self.totals[name] = self.totals.get(name, 0.0) + now - self.last
            self.last = now

    def report(self, steps: int) -> str:
        line = " ".join(f"{k} {1e3 * v / max(steps, 1):.3f}" for k, v in self.totals.items())
        self.totals = {}
        return line


# ---------------------------------------------------------------------------------------
# The run


def main(argv: Optional[List[str]] = None) -> int:
    args = parse_args(argv)
    run_dir = Path(args.run_dir)
    if args.fresh:
        shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    env = gym.make(args.env_id)
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        print(f"{args.env_id}: the action space must be a bounded Box; got {space}", file=sys.stderr)
        return 2
    low, high = space.low.astype(np.float64).ravel(), space.high.astype(np.float64).ravel()
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), low.size
    if args.min_level is None:  # resolved before the comparison with a saved run's options
        args.min_level = max(0, initial_depth(act_dim, args.size) - 1)

    meta_path = run_dir / "meta.json"
    config = {k: v for k, v in vars(args).items()}
    meta: Dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    if meta.get("status") == "finished" and meta.get("steps", 0) >= args.total_steps:
        print(f"{run_dir}: finished already ({meta['steps']} steps); --fresh to redo it", file=sys.stderr)
        return 0
    resume = (run_dir / "checkpoint").exists() or (run_dir / "checkpoint.old").exists()
    if resume:
        changed = {k for k in config if k not in RESUMABLE_CHANGES and meta.get("config", {}).get(k) != config[k]}
        if changed:
            print(f"refusing to resume {run_dir}: options differ from the saved run: {sorted(changed)} (use --fresh to start over)", file=sys.stderr)
            return 2
    tag = f"[{args.env_id} {args.arm}{'' if args.arm == 'continuous' else f' {args.size}/K{args.k}'} s{args.seed}]"

    wolpertinger = args.arm in ("uniform", "adaptive")
    adaptive = args.arm in ("adaptive", "snap")
    session = None
    session_file = run_dir / "session.bin"
    if args.arm != "continuous":
        if resume and args.server is None and (run_dir / "checkpoint" / "session.bin").exists():
            shutil.copy2(run_dir / "checkpoint" / "session.bin", session_file)
        session = make_session(args, low, high, session_file, resume)
    if args.arm == "snap":
        from adaspace.gym import SnapToActionSet

        # record=False: the agent records the actions itself at adaptation time (module doc).
        env = SnapToActionSet(env, session=session, record=False)

    nets = Nets(obs_dim, act_dim, args.hidden, low, high)
    opt = optax.adam(args.lr)
    fns = make_functions(nets, args, opt)
    state = initial_state(nets, opt, args.seed)
    host = HostNets(nets)
    rb = ReplayBuffer(min(args.buffer_size, args.total_steps), obs_dim, act_dim)
    rng = np.random.default_rng(args.seed)
    key = jax.random.PRNGKey(args.seed + 1_000_003)
    pending: List[np.ndarray] = []
    step, episode, wall_before = 0, 0, 0.0

    obs, _ = env.reset(seed=args.seed)
    if resume:
        state, extra = load_checkpoint(run_dir, state, rb)
        step, episode, wall_before = extra["step"], extra["episode"], extra["wall_time"]
        rng.bit_generator.state = extra["rng"]
        key = jnp.asarray(np.array(extra["key"], dtype=np.uint32))
        env.unwrapped.np_random.bit_generator.state = extra["env_rng"]
        pending = list(extra["pending"].reshape(-1, act_dim)) if extra["pending"].size else []
        obs, _ = env.reset()  # checkpoints are taken at episode ends: the next episode starts here
        print(f"{tag} resumed at step {step} (episode {episode})", file=sys.stderr, flush=True)
    host_params = HostNets.host_params({"actor": state["actor"], "critics": state["critics"]})
    meta.update(config=config, status="running", env_id=args.env_id, arm=args.arm, seed=args.seed)
    meta.setdefault("code_sha256", {})[str(step)] = __import__("hashlib").sha256(Path(__file__).read_bytes()).hexdigest()
    meta.setdefault("versions", {"jax": jax.__version__, "gymnasium": gym.__version__, "numpy": np.__version__, "python": sys.version.split()[0]})
    meta_path.write_text(json.dumps(meta, indent=1))

    resume_step = step if resume else None
    ep_log = CsvLog(run_dir / "episodes.csv", ["global_step", "episode", "return", "length", "set_version", "wall_time"], resume_step)
    ev_log = CsvLog(run_dir / "evals.csv", ["global_step", "eval_episode", "return", "length", "set_version"], resume_step)
    ad_log = CsvLog(
        run_dir / "adapt.csv",
        ["global_step", "samples", "swapped", "stop_reason", "version", "error_before", "error_after", "reach_p50", "resolution_p50"],
        resume_step,
    )

    def set_version() -> int:
        return 0 if session is None else int(session.refresh().version)

    def evaluate() -> List[float]:
        """`--eval-episodes` deterministic episodes (no noise, record=False), batched over
        envs with fixed seeds, the same at every evaluation."""
        envs = [gym.make(args.env_id) for _ in range(args.eval_episodes)]
        o = np.stack([e.reset(seed=10**6 + 1000 * args.seed + i)[0] for i, e in enumerate(envs)]).astype(np.float32)
        done = np.zeros(len(envs), bool)
        rets, lens = np.zeros(len(envs)), np.zeros(len(envs), int)
        while not done.all():
            live = np.flatnonzero(~done)
            a = host.actor(host_params["actor"], o[live])
            if session is not None:
                res = session.nearest(a, k=args.k if wolpertinger else 1, record=False)
                cands = np.clip(res.actions, low, high).astype(np.float32)
                a = cands[np.arange(len(live)), host.pick(host_params["critics"], o[live], cands)] if wolpertinger else cands[:, 0]
            for j, i in enumerate(live):
                o2, r, term, trunc, _ = envs[i].step(a[j])
                o[i], rets[i], lens[i] = o2, rets[i] + r, lens[i] + 1
                done[i] = term or trunc
        for e in envs:
            e.close()
        v = set_version()
        for i in range(len(envs)):
            ev_log.write(global_step=step, eval_episode=i, **{"return": f"{rets[i]:.3f}"}, length=lens[i], set_version=v)
        return list(rets)

    def adapt_now() -> None:
        nonlocal pending
        samples = np.asarray(pending, dtype=np.float32).reshape(-1, act_dim)
        pending = []
        if samples.shape[0] == 0:
            return
        session.nearest(samples, k=1, record=True)  # type: ignore[union-attr]
        rep = session.adapt(max_iterations=args.max_iterations)  # type: ignore[union-attr]
        st = session.stats()  # type: ignore[union-attr]
        ad_log.write(
            global_step=step, samples=samples.shape[0], swapped=int(rep.swapped), stop_reason=rep.stop_reason,
            version=set_version(), error_before=rep.mean_error_before, error_after=rep.mean_error_after,
            reach_p50=getattr(st, "reach_p50", ""), resolution_p50=getattr(st, "resolution_p50", ""),
        )

    ep_return, ep_len = 0.0, 0
    last_eval: Optional[float] = None
    recent: List[float] = []
    t_start = time.time()
    t_window, step_window, cpu_window = time.time(), step, time.process_time()
    next_ckpt = (step // args.checkpoint_every + 1) * args.checkpoint_every
    stopped = False
    sec = Sections(args.profile)
    while step < args.total_steps:
        sec.mark("other")  # evaluation, adaptation, logs and checkpoints of the last step
        # --- act
        if step < args.learning_starts:
            proto = rng.uniform(low, high).astype(np.float32)
        else:
            proto = host.actor(host_params["actor"], np.asarray(obs, np.float32)[None])[0]
            sec.mark("act")
        if step >= args.learning_starts:
            noisy = np.clip(proto + rng.normal(0.0, args.exploration_noise, act_dim) * (high - low) / 2.0, low, high).astype(np.float32)
        else:
            noisy = proto
        if wolpertinger:
            kq = args.k if step >= args.learning_starts else 1
            sec.mark("noise")
            cands = np.clip(session.nearest(noisy, k=kq, record=False).actions[0], low, high).astype(np.float32)  # type: ignore[union-attr]
            sec.mark("nearest_act")
            if step >= args.learning_starts:
                action = cands[int(host.pick(host_params["critics"], np.asarray(obs, np.float32)[None], cands[None])[0])]
                sec.mark("pick")
                pending.append(proto)  # the noise-free proto-action: what the set adapts to
            else:
                action = cands[0]
        else:
            action = noisy
            if args.arm == "snap" and step >= args.learning_starts:
                pending.append(noisy)
        sec.mark("act_other")
        next_obs, reward, terminated, truncated, info = env.step(action)
        sec.mark("env_step")
        executed = info["adaspace_action"] if args.arm == "snap" else action
        rb.add(obs, next_obs, executed, float(reward), bool(terminated))
        obs = next_obs
        ep_return += float(reward)
        ep_len += 1
        step += 1

        # --- learn
        if step > args.learning_starts:
            sec.mark("buffer_add")
            batch = rb.sample(rng, args.batch_size)
            sec.mark("sample")
            batch = jax.device_put(batch)
            sec.mark("to_device", batch)
            with_actor = step % args.policy_frequency == 0
            if wolpertinger:
                tp, key = fns["target_proto"](state["actor_target"], batch, key)
                tp = np.asarray(tp)
                sec.mark("target_proto")
                cands = np.clip(session.nearest(tp, k=args.k, record=False).actions, low, high).astype(np.float32)  # type: ignore[union-attr]
                sec.mark("nearest_target")
                state, _ = fns["learn_wolpertinger"](state, batch, cands, with_actor)
            else:
                state, key, _ = fns["learn_continuous"](state, batch, key, with_actor)
            sec.mark("learn_with_actor" if with_actor else "learn_critic_only", state)
            # Host views of what acting reads: the actor changes only with an actor step,
            # and only Wolpertinger's pick reads the critic.
            if with_actor:
                host_params["actor"] = HostNets.host_params(state["actor"])
            if wolpertinger:
                host_params["critics"] = HostNets.host_params(state["critics"])
            sec.mark("to_host")

        if adaptive and step % args.adapt_every == 0 and step > args.learning_starts:
            adapt_now()
        if step % args.eval_every == 0 or step == args.total_steps:
            last_eval = float(np.mean(evaluate()))

        if terminated or truncated:
            episode += 1
            ep_log.write(global_step=step, episode=episode, **{"return": f"{ep_return:.3f}"}, length=ep_len, set_version=set_version(), wall_time=f"{wall_before + time.time() - t_start:.1f}")
            recent = (recent + [ep_return])[-10:]
            ep_return, ep_len = 0.0, 0
            # The env's RNG as the next episode's reset finds it: a resumed run resets
            # from this state and starts the same episode as an uninterrupted one.
            env_rng_before_reset = env.unwrapped.np_random.bit_generator.state
            obs, _ = env.reset()
            if step >= next_ckpt or step >= args.total_steps:
                extra = dict(
                    step=step, episode=episode, wall_time=wall_before + time.time() - t_start,
                    rng=rng.bit_generator.state, key=np.asarray(key).tolist(),
                    env_rng=env_rng_before_reset, pending=np.asarray(pending, np.float32).reshape(-1, act_dim),
                )
                save_checkpoint(run_dir, state, rb, extra, session_file if session is not None and args.server is None else None)
                next_ckpt = (step // args.checkpoint_every + 1) * args.checkpoint_every
                if args.plot:
                    write_plot(run_dir, f"{args.env_id} {args.arm} {args.size if session else ''} seed {args.seed}")
                if args.stop_after is not None and step >= args.stop_after:
                    print(f"{tag} stopped at step {step} after its checkpoint (--stop-after {args.stop_after})", file=sys.stderr, flush=True)
                    stopped = True
                    break
            # An episode cut by the step budget is not logged (it has no end).

        if step % args.progress_every == 0:
            now = time.time()
            sps = (step - step_window) / max(now - t_window, 1e-9)
            # CPU time per step: what a step costs whatever else the machine runs.
            cpu_ms = 1e3 * (time.process_time() - cpu_window) / max(step - step_window, 1)
            if args.profile:
                print(f"{tag} step {step} profile, CPU ms per step: {sec.report(step - step_window)}", file=sys.stderr, flush=True)
            t_window, step_window, cpu_window = now, step, time.process_time()
            elapsed = wall_before + now - t_start
            eta = (args.total_steps - step) / max(sps, 1e-9)
            print(
                f"{tag} step {step}/{args.total_steps} ep {episode} ret10 {np.mean(recent) if recent else float('nan'):.1f} "
                f"eval {last_eval if last_eval is not None else float('nan'):.1f} set v{set_version()} {sps:.0f} steps/s {cpu_ms:.2f} ms CPU/step "
                f"elapsed {elapsed / 60:.1f} min eta {eta / 60:.1f} min",
                file=sys.stderr, flush=True,
            )

    wall = wall_before + time.time() - t_start
    for log in (ep_log, ev_log, ad_log):
        log.close()
    if not stopped:
        # The budget ends mid-episode: the final checkpoint (for extending the run) is at
        # the last episode end; what the run reports is complete.
        meta.update(status="finished", steps=step, episodes=episode, wall_time_s=round(wall, 1), final_eval_mean=last_eval)
        if session is not None:
            np.savez(run_dir / "final_action_set.npz", points=session.action_set().points, version=set_version())
        if args.plot:
            write_plot(run_dir, f"{args.env_id} {args.arm} {args.size if session else ''} seed {args.seed}")
        print(f"{tag} finished: {step} steps in {wall / 60:.1f} min, final eval {last_eval:.1f}", file=sys.stderr, flush=True)
    else:
        meta.update(status="stopped", steps=step, wall_time_s=round(wall, 1))
    meta_path.write_text(json.dumps(meta, indent=1))
    if session is not None:
        session.close()
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
