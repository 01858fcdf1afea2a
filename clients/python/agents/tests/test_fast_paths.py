"""The agent's fast paths compute the plain definitions: the numpy acting (actor and Q1's
pick on the host), the packed replay rows, and the fused jitted learning step (critic
step, then the actor step with the soft target updates, the PRNG key split inside) against
the same maths written out step by step with the twin critics as one vmapped network
(the agent's original formulation). Agreement is to float32 rounding."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

jax = pytest.importorskip("jax")
optax = pytest.importorskip("optax")
pytest.importorskip("gymnasium")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import wolpertinger_td3 as agent  # noqa: E402

import jax.numpy as jnp  # noqa: E402

OBS, ACT, HIDDEN, B, K = 5, 2, 16, 32, 4
LOW, HIGH = np.array([-2.0, -0.5]), np.array([2.0, 1.5])


def setup(seed: int = 0):
    args = agent.parse_args(["--hidden", str(HIDDEN), "--batch-size", str(B)])
    nets = agent.Nets(OBS, ACT, HIDDEN, LOW, HIGH)
    opt = optax.adam(args.lr)
    state = agent.initial_state(nets, opt, seed)
    rng = np.random.default_rng(seed)
    rb = agent.ReplayBuffer(64, OBS, ACT)
    for i in range(64):
        rb.add(rng.normal(size=OBS), rng.normal(size=OBS), rng.uniform(LOW, HIGH), float(rng.normal()), bool(i % 7 == 0))
    return args, nets, opt, state, rng, rb


def plain_q(nets, critics, obs, act):
    """Both critics as one network vmapped over the stacked pair."""
    x = jnp.concatenate([obs, act], axis=-1)
    return jax.vmap(agent.mlp, in_axes=(0, None))(critics, x)[..., 0]


def plain_target_noise_action(args, nets, actor_target, next_obs, key):
    key, sub = jax.random.split(key)  # outside any jit, as a step-by-step loop does it
    noise = jnp.clip(jax.random.normal(sub, (next_obs.shape[0], ACT)) * args.policy_noise, -args.noise_clip, args.noise_clip) * nets.scale
    return jnp.clip(nets.actor(actor_target, next_obs) + noise, nets.low, nets.high), key


def plain_learn(args, nets, opt, state, batch, next_q, with_actor):
    y = batch["rewards"] + args.gamma * (1.0 - batch["terminations"]) * next_q

    def critic_loss(critics):
        q = plain_q(nets, critics, batch["obs"], batch["actions"])
        return ((q - y[None]) ** 2).mean(axis=1).sum()

    grads = jax.grad(critic_loss)(state["critics"])
    updates, q_opt = opt.update(grads, state["q_opt"], state["critics"])
    state = dict(state, critics=optax.apply_updates(state["critics"], updates), q_opt=q_opt)
    if not with_actor:
        return state

    def actor_loss(actor):
        first = jax.tree_util.tree_map(lambda p: p[0], state["critics"])
        return -agent.mlp(first, jnp.concatenate([batch["obs"], nets.actor(actor, batch["obs"])], -1))[..., 0].mean()

    grads = jax.grad(actor_loss)(state["actor"])
    updates, actor_opt = opt.update(grads, state["actor_opt"], state["actor"])
    actor = optax.apply_updates(state["actor"], updates)
    soft = lambda t, s: jax.tree_util.tree_map(lambda a, b: (1 - args.tau) * a + args.tau * b, t, s)  # noqa: E731
    return dict(state, actor=actor, actor_opt=actor_opt, actor_target=soft(state["actor_target"], actor), critics_target=soft(state["critics_target"], state["critics"]))


def assert_trees_close(a, b, rtol=2e-5, atol=2e-6):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def test_packed_replay_rows_hold_each_field_and_save_per_field(tmp_path: Path) -> None:
    rb = agent.ReplayBuffer(8, OBS, ACT)
    rng = np.random.default_rng(1)
    added = [(rng.normal(size=OBS), rng.normal(size=OBS), rng.uniform(LOW, HIGH), float(rng.normal()), bool(i % 2)) for i in range(10)]
    for t in added:
        rb.add(*t)
    assert rb.size == 8 and rb.pos == 2  # wrapped around: rows 0 and 1 are the 9th and 10th
    unpack = agent.make_functions(agent.Nets(OBS, ACT, HIDDEN, LOW, HIGH), agent.parse_args([]), optax.adam(1e-3))["unpack"]
    fields = {k: np.asarray(v) for k, v in unpack(jnp.asarray(rb.rows)).items()}
    for i, (o, o2, a, r, d) in enumerate(added[2:], start=2):  # the first two were overwritten
        slot = i % 8
        np.testing.assert_array_equal(fields["obs"][slot], np.float32(o))
        np.testing.assert_array_equal(fields["next_obs"][slot], np.float32(o2))
        np.testing.assert_array_equal(fields["actions"][slot], np.float32(a))
        assert fields["rewards"][slot] == np.float32(r) and fields["terminations"][slot] == np.float32(d)
    # Saved one array per field (the format older checkpoints have) and loaded back.
    rb.save(tmp_path / "replay.npz")
    with np.load(tmp_path / "replay.npz") as z:
        assert set(z.files) == {"size", "pos", "obs", "next_obs", "actions", "rewards", "terminations"}
        assert z["obs"].shape == (8, OBS) and z["rewards"].shape == (8,)
    again = agent.ReplayBuffer(8, OBS, ACT)
    again.load(tmp_path / "replay.npz")
    np.testing.assert_array_equal(again.rows, rb.rows)
    assert (again.size, again.pos) == (8, 2)
    # A sample is whole rows, drawn with the generator's integers as before.
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    np.testing.assert_array_equal(rb.sample(a, 16), rb.rows[b.integers(0, 8, size=16)])


def test_host_acting_matches_the_jax_networks() -> None:
    args, nets, opt, state, rng, rb = setup()
    host = agent.HostNets(nets)
    hp = agent.HostNets.host_params({"actor": state["actor"], "critics": state["critics"]})
    obs = rng.normal(size=(7, OBS)).astype(np.float32)
    np.testing.assert_allclose(host.actor(hp["actor"], obs), np.asarray(nets.actor(state["actor"], jnp.asarray(obs))), rtol=1e-5, atol=1e-6)
    cands = rng.uniform(LOW, HIGH, (7, K, ACT)).astype(np.float32)
    q1 = np.asarray(plain_q(nets, state["critics"], jnp.broadcast_to(jnp.asarray(obs)[:, None], (7, K, OBS)), jnp.asarray(cands))[0])
    gaps = np.sort(q1, axis=1)[:, -1] - np.sort(q1, axis=1)[:, -2]
    assert gaps.min() > 1e-4  # no near-tie that float rounding could flip
    np.testing.assert_array_equal(host.pick(hp["critics"], obs, cands), q1.argmax(axis=1))


@pytest.mark.parametrize("with_actor", [False, True])
def test_the_fused_wolpertinger_step_is_the_step_by_step_one(with_actor: bool) -> None:
    args, nets, opt, state, rng, rb = setup()
    fns = agent.make_functions(nets, args, opt)
    packed = rb.sample(rng, B)
    batch = {k: jnp.asarray(v) for k, v in fns["unpack"](jnp.asarray(packed)).items()}
    key = jax.random.PRNGKey(7)
    tp, key_after = fns["target_proto"](state["actor_target"], jnp.asarray(packed), key)
    tp_plain, key_plain = plain_target_noise_action(args, nets, state["actor_target"], batch["next_obs"], key)
    np.testing.assert_array_equal(np.asarray(key_after), np.asarray(key_plain))
    np.testing.assert_allclose(np.asarray(tp), np.asarray(tp_plain), rtol=1e-6, atol=1e-6)
    cands = rng.uniform(LOW, HIGH, (B, K, ACT)).astype(np.float32)
    fused, _ = fns["learn_wolpertinger"](state, jnp.asarray(packed), cands, with_actor)
    # max over the K candidates of the min over the twin target critics
    obs = jnp.broadcast_to(batch["next_obs"][:, None, :], (B, K, OBS))
    next_q = plain_q(nets, state["critics_target"], obs, jnp.asarray(cands)).min(axis=0).max(axis=1)
    assert_trees_close(fused, plain_learn(args, nets, opt, state, batch, next_q, with_actor))
    changed = [not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree_util.tree_leaves(fused["actor"]), jax.tree_util.tree_leaves(state["actor"]))]
    assert all(changed) if with_actor else not any(changed)


@pytest.mark.parametrize("with_actor", [False, True])
def test_the_fused_td3_step_is_the_step_by_step_one(with_actor: bool) -> None:
    args, nets, opt, state, rng, rb = setup(3)
    fns = agent.make_functions(nets, args, opt)
    packed = rb.sample(rng, B)
    batch = {k: jnp.asarray(v) for k, v in fns["unpack"](jnp.asarray(packed)).items()}
    key = jax.random.PRNGKey(11)
    fused, key_after, _ = fns["learn_continuous"](state, jnp.asarray(packed), key, with_actor)
    a_next, key_plain = plain_target_noise_action(args, nets, state["actor_target"], batch["next_obs"], key)
    np.testing.assert_array_equal(np.asarray(key_after), np.asarray(key_plain))
    next_q = plain_q(nets, state["critics_target"], batch["next_obs"], a_next).min(axis=0)
    assert_trees_close(fused, plain_learn(args, nets, opt, state, batch, next_q, with_actor))
