//! The agent's per-step costs at the sizes (400-300 networks, batch 64, 1-D
//! cart-pole observations): one DDPG update, and one decision's network work (actor
//! forward plus the critic over K = 25 candidates).

use std::hint::black_box;

use adaspace_agent::ddpg::{Ddpg, DdpgConfig};
use adaspace_agent::replay::Batch;
use criterion::{criterion_group, criterion_main, Criterion};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn random_batch(rng: &mut StdRng, len: usize, obs: usize, act: usize) -> Batch {
    let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    Batch {
        len,
        obs: draw(len * obs),
        action: draw(len * act),
        reward: draw(len),
        next_obs: draw(len * obs),
        not_done: vec![1.0; len],
    }
}

fn bench_update(c: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(1);
    let mut ddpg = Ddpg::new(4, 1, DdpgConfig::default(), &mut rng).unwrap();
    let batch = random_batch(&mut rng, 64, 4, 1);
    c.bench_function("ddpg_update_400_300_batch64", |b| {
        b.iter(|| black_box(ddpg.update(black_box(&batch)).unwrap()))
    });

    let obs = [0.01f32, -0.2, 0.03, 0.1];
    let candidates: Vec<f32> = (0..25).map(|i| -1.0 + i as f32 / 12.0).collect();
    c.bench_function("decide_actor_plus_critic_k25", |b| {
        b.iter(|| {
            let p = ddpg.proto_action(black_box(&obs)).unwrap();
            let q = ddpg.q_values(black_box(&obs), black_box(&candidates)).unwrap();
            black_box((p, q))
        })
    });
}

criterion_group!(benches, bench_update);
criterion_main!(benches);
