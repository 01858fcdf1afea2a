"""Example: Pendulum-v1 driven through an adaptive discrete action set.

A hand-written energy-pumping swing-up + PD balance controller produces continuous
proto-actions (torques in [-2, 2]); `adaspace.gym.SnapToActionSet` snaps each one onto
the session's discrete set before the env steps, and `info["adaspace_action"]` is the
torque the env executed. The server records the proto-actions and, every
`--adapt-every` of them, adapts the set to where they fall: points move out toward the
saturated torques at the ends of the range (the swing-up) and in toward small torques
near 0 (the balancing), leaving fewer in between.

The set never holds ±2 itself: each discrete action is the centre of a cell of the
server's binary tree over [-2, 2], so a point at tree level L is at most
2 - 4 / 2^(L+1) (the uniform initial set of 15 tops out at 1.75, of 31 at 1.875) and
even the deepest level the session allows gets only within 4 / 2^(max_depth+1) of 2.
The run prints these bounds. Each swap is printed as it happens (from a `watch()`
stream), and with matplotlib installed the set per version is plotted over the
proto-action histogram. The wrapper deletes its session on `env.close()` (`--keep`
keeps it).

    python examples/gym_pendulum.py                     # starts a local adaspace server
    python examples/gym_pendulum.py --target 127.0.0.1:50051 --plot pendulum.png
"""

from __future__ import annotations

import argparse
import threading
import time

import gymnasium as gym
import numpy as np

import adaspace
from adaspace.gym import ADASPACE_ACTION_KEY, SnapToActionSet


def controller(obs: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """Energy-based swing-up, PD near the top. Pendulum-v1: theta = 0 is upright and
    theta'' = 15 sin(theta) + 3 u, so E = theta'^2 / 2 + 15 (cos(theta) - 1) is 0 at rest
    upright and dE/dt = 3 u theta'."""
    cos_t, sin_t, dtheta = obs
    theta = np.arctan2(sin_t, cos_t)
    if cos_t > 0.9:
        u = -(12.0 * theta + 2.5 * dtheta)
    else:
        energy = 0.5 * dtheta**2 + 15.0 * (cos_t - 1.0)
        u = 2.0 * np.sign(dtheta * -energy) if abs(dtheta) > 1e-3 else 2.0
    u += rng.normal(0.0, noise)
    return np.array([np.clip(u, -2.0, 2.0)], dtype=np.float32)


def run(client: adaspace.Client, args: argparse.Namespace) -> None:
    env = SnapToActionSet(
        gym.make("Pendulum-v1"),
        client,
        args.size,
        adaptation="auto",
        adapt_every=args.adapt_every,
        delete_on_close=not args.keep,
    )
    session = env.session
    sets = {1: session.action_set().points[:, 0].copy()}
    protos: list = []

    watch = session.watch(include_points=True)

    def on_swaps() -> None:
        for ev in watch:
            sets[ev.version] = ev.action_set.points[:, 0].copy()
            print(
                f"  swap -> version {ev.version}: {ev.points} actions, "
                f"mean error {ev.mean_error_before:.5f} -> {ev.mean_error_after:.5f}"
            )

    watcher = threading.Thread(target=on_swaps, daemon=True)
    watcher.start()

    rng = np.random.default_rng(args.seed)
    low, high = float(session.low[0]), float(session.high[0])
    depth = session.info.max_depth
    print(
        f"session {session.id}: {session.info.points} uniform actions in [{low:g}, {high:g}], "
        f"the largest {sets[1].max():.6g}; at the depth limit ({depth}) the largest "
        f"representable torque is {high - (high - low) / 2 ** (depth + 1):.9g}, never {high:g}"
    )
    executed_max = 0.0
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=args.seed + episode)
        total, done = 0.0, False
        while not done:
            proto = controller(obs, rng, args.noise)
            protos.append(float(proto[0]))
            obs, reward, terminated, truncated, info = env.step(proto)
            executed_max = max(executed_max, abs(float(info[ADASPACE_ACTION_KEY][0])))
            total += float(reward)
            done = terminated or truncated
        print(f"episode {episode}: return {total:8.1f}  (action set version {info['adaspace_version']})")

    # Adaptation runs in the background on the server (and counts itself before its
    # swap is persisted and visible): let the last one and its swap event land, then
    # report.
    expected = session.stats().recorded_samples // args.adapt_every
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        stats = session.stats()
        if stats.adaptations >= expected and max(sets) >= stats.version:
            time.sleep(0.3)
            settled = session.stats()
            if settled.version == stats.version and max(sets) >= settled.version:
                break
        time.sleep(0.05)
    stats = session.stats()
    print(
        f"{stats.queries} proto-actions, {stats.adaptations} adaptations, {stats.swaps} swaps, "
        f"{stats.refused_swaps} refused; final set ({stats.points} actions):"
    )
    final = np.sort(session.action_set().points[:, 0])
    print(np.round(final, 3))
    print(
        f"largest torque in the final set {final.max():.6g} (initially {sets[1].max():.6g}); "
        f"largest executed |torque| {executed_max:.6g}"
    )
    watch.close()
    watcher.join(5)
    if args.plot:
        plot(sets, np.array(protos), args.plot)
    env.close()  # deletes the session unless --keep


def plot(sets: dict, protos: np.ndarray, path: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plot (pip install matplotlib)")
        return
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), height_ratios=[2, 1])
    for version, points in sorted(sets.items()):
        top.scatter(points, np.full_like(points, version), marker="|", s=300)
    top.set_ylabel("action-set version")
    top.set_title("Pendulum-v1: discrete torques per version (adaspace)")
    top.set_yticks(sorted(sets))
    bottom.hist(protos, bins=80, range=(-2, 2), color="grey")
    bottom.set_xlabel("torque")
    bottom.set_ylabel("proto-actions")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"plot written to {path}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--target", help="host:port of a running server (default: start one locally)")
    p.add_argument("--token", help="bearer token, if the server wants one")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--size", type=int, default=15, help="discrete actions in the set")
    p.add_argument("--adapt-every", type=int, default=1000)
    p.add_argument("--noise", type=float, default=0.1, help="controller noise (torque std)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plot", default="pendulum_adaptation.png", help="PNG path ('' for none)")
    p.add_argument("--keep", action="store_true", help="keep the session on the server")
    args = p.parse_args()
    if args.target:
        with adaspace.Client(args.target, token=args.token) as client:
            run(client, args)
    else:
        with adaspace.LocalServer() as server, adaspace.Client(server.target) as client:
            print(f"started adaspace at {server.target} (data in {server.data_dir})")
            run(client, args)


if __name__ == "__main__":
    main()
