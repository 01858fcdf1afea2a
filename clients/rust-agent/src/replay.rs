//! Experience replay: a fixed-capacity ring buffer of transitions, sampled uniformly.
//!
//! Transitions are stored flat (one `Vec<f32>` per field) so a sampled batch is a few
//! contiguous copies that go straight into tensors.

use rand::Rng;

/// A sampled mini-batch, each field packed row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub len: usize,
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 0 where the episode terminated (no bootstrap), 1 otherwise (including truncation).
    pub not_done: Vec<f32>,
}

/// Ring buffer of `(s, a, r, s', not_done)`.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    not_done: Vec<f32>,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            capacity,
            obs_dim,
            act_dim,
            len: 0,
            next: 0,
            obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * act_dim],
            reward: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            not_done: vec![0.0; capacity],
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Store one transition, overwriting the oldest when full.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
    ) {
        let i = self.next;
        self.obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(obs);
        self.action[i * self.act_dim..(i + 1) * self.act_dim].copy_from_slice(action);
        self.reward[i] = reward;
        self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(next_obs);
        self.not_done[i] = if terminated { 0.0 } else { 1.0 };
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Sample `n` transitions uniformly with replacement into `out` (reusing its storage).
    pub fn sample_into(&self, n: usize, rng: &mut impl Rng, out: &mut Batch) {
        out.len = n;
        out.obs.clear();
        out.action.clear();
        out.reward.clear();
        out.next_obs.clear();
        out.not_done.clear();
        if self.len == 0 {
            out.len = 0;
            return;
        }
        for _ in 0..n {
            let i = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]);
            out.action.extend_from_slice(&self.action[i * self.act_dim..(i + 1) * self.act_dim]);
            out.reward.push(self.reward[i]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim]);
            out.not_done.push(self.not_done[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn overwrites_oldest_when_full_and_samples_stored_rows() {
        let mut buf = ReplayBuffer::new(3, 2, 1);
        for t in 0..5 {
            let v = t as f32;
            buf.push(&[v, v], &[-v], v * 10.0, &[v + 1.0, v + 1.0], t == 4);
        }
        assert_eq!(buf.len(), 3);
        let mut rng = StdRng::seed_from_u64(0);
        let mut batch = Batch::default();
        buf.sample_into(200, &mut rng, &mut batch);
        assert_eq!(batch.obs.len(), 400);
        let mut seen = std::collections::BTreeSet::new();
        for j in 0..batch.len {
            let v = batch.obs[2 * j];
            // Only the last three transitions (2, 3, 4) survive, each internally consistent.
            assert!((2.0..=4.0).contains(&v), "{v}");
            assert_eq!(batch.action[j], -v);
            assert_eq!(batch.reward[j], v * 10.0);
            assert_eq!(batch.next_obs[2 * j + 1], v + 1.0);
            assert_eq!(batch.not_done[j], if v == 4.0 { 0.0 } else { 1.0 });
            seen.insert(v as i32);
        }
        assert_eq!(seen.len(), 3);
    }
}
