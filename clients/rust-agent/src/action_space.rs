//! Where the agent gets its discrete actions: the K nearest points of an action set.
//!
//! [`DiscreteActionSpace`] is the seam between the Wolpertinger agent and the adaspace
//! server: the agent only ever asks for the K discrete actions nearest a proto-action.
//! [`UniformGrid`] answers locally from a fixed uniform grid (the thesis's baseline, and
//! how the agent trains and is tested without a server, and a speed reference); the gRPC
//! implementation over `NearestActions`, [`crate::grpc_space::GrpcActionSpace`], is the
//! default.
//!
//! Conventions match the server's (`proto/adaspace/v1/action_space.proto`): coordinates
//! are in the action box (`low..high`), distances are Euclidean in the unit cube (the box
//! scaled to `[0, 1]^n`), so axes of different ranges weigh the same.

/// Errors from an action-space lookup.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ActionSpaceError {
    #[error("proto-action has {got} components, the action space has {expected}")]
    Dim { expected: usize, got: usize },
    #[error("k must be at least 1")]
    ZeroK,
    #[error("invalid action box: {0}")]
    InvalidBox(String),
    /// A call failed with a gRPC status (`code` as the server or the transport set it;
    /// an unreachable server is `Unavailable`), so a caller can tell a refused request
    /// from a server that went away.
    #[error("{call} failed ({code:?}): {message}")]
    Service { call: &'static str, code: tonic::Code, message: String },
    /// The client's own machinery failed: its runtime, or the embedded server starting
    /// or stopping.
    #[error("{what}: {reason}")]
    Local { what: &'static str, reason: String },
    /// No server URL, and this build has no embedded server to start instead.
    #[error(
        "no adaspace server URL given (--server), and this build has no embedded server \
         (the `embedded` feature is off)"
    )]
    NoServer,
}

impl ActionSpaceError {
    /// The failure of gRPC call `call` with `status`.
    pub fn status(call: &'static str, status: &tonic::Status) -> Self {
        Self::Service { call, code: status.code(), message: status.message().to_owned() }
    }

    /// The gRPC code of a failed call (`None` for errors raised before any call).
    pub fn code(&self) -> Option<tonic::Code> {
        match self {
            Self::Service { code, .. } => Some(*code),
            _ => None,
        }
    }
}

/// A source of discrete actions near a continuous proto-action. (Not called
/// `ActionSpaceClient`: that is the client tonic generates for the service.)
pub trait DiscreteActionSpace: Send + std::fmt::Debug {
    /// The `min(k, len)` discrete actions nearest `proto` (box coordinates), nearest first.
    fn nearest(&mut self, proto: &[f32], k: usize) -> Result<Vec<Vec<f32>>, ActionSpaceError>;
    /// Version of the action set the last answer came from (bumps on every swap).
    fn version(&self) -> u64;
    /// Number of discrete actions in the current set.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// So the command line can pick the implementation at run time.
impl<T: DiscreteActionSpace + ?Sized> DiscreteActionSpace for Box<T> {
    fn nearest(&mut self, proto: &[f32], k: usize) -> Result<Vec<Vec<f32>>, ActionSpaceError> {
        (**self).nearest(proto, k)
    }
    fn version(&self) -> u64 {
        (**self).version()
    }
    fn len(&self) -> usize {
        (**self).len()
    }
}

/// A fixed uniform grid over an action box, with brute-force exact K-NN.
///
/// Brute force is the right tool at these sizes (hundreds to a few thousand points): a
/// linear scan of contiguous floats costs about a microsecond per 255 points, less than
/// one network layer.
#[derive(Debug, Clone)]
pub struct UniformGrid {
    dim: usize,
    /// Points, packed row-major, in unit-cube coordinates.
    unit: Vec<f32>,
    low: Vec<f32>,
    span: Vec<f32>,
    /// Scratch for distances, kept to avoid an allocation per lookup.
    scratch: Vec<(f32, u32)>,
}

impl UniformGrid {
    /// A grid with `per_axis[i]` evenly spaced points on axis `i`, both ends included
    /// (a single point sits in the middle).
    pub fn new(low: &[f32], high: &[f32], per_axis: &[usize]) -> Result<Self, ActionSpaceError> {
        let dim = low.len();
        if dim == 0 || high.len() != dim || per_axis.len() != dim {
            return Err(ActionSpaceError::InvalidBox(format!(
                "low {low:?}, high {high:?}, points per axis {per_axis:?}"
            )));
        }
        if low.iter().zip(high).any(|(l, h)| l.partial_cmp(h) != Some(std::cmp::Ordering::Less)) // rejects NaN too
            || per_axis.contains(&0)
        {
            return Err(ActionSpaceError::InvalidBox(format!(
                "need low < high and at least one point per axis: {low:?} {high:?} {per_axis:?}"
            )));
        }
        let total: usize = per_axis.iter().product();
        let mut unit = Vec::with_capacity(total * dim);
        for index in 0..total {
            let mut rest = index;
            for &n in per_axis {
                let i = rest % n;
                rest /= n;
                unit.push(if n == 1 { 0.5 } else { i as f32 / (n - 1) as f32 });
            }
        }
        Ok(Self {
            dim,
            unit,
            low: low.to_vec(),
            span: low.iter().zip(high).map(|(l, h)| h - l).collect(),
            scratch: Vec::with_capacity(total),
        })
    }

    /// A grid of about `size` points: `round(size^(1/n))` per axis, at least 1.
    pub fn with_size(low: &[f32], high: &[f32], size: usize) -> Result<Self, ActionSpaceError> {
        let n = low.len().max(1);
        let per = ((size as f64).powf(1.0 / n as f64).round() as usize).max(1);
        Self::new(low, high, &vec![per; n])
    }

    /// Every point, in box coordinates.
    pub fn points(&self) -> Vec<Vec<f32>> {
        self.unit.chunks(self.dim).map(|u| self.to_box(u)).collect()
    }

    fn to_box(&self, u: &[f32]) -> Vec<f32> {
        u.iter().zip(&self.low).zip(&self.span).map(|((u, l), s)| l + u * s).collect()
    }
}

impl DiscreteActionSpace for UniformGrid {
    fn nearest(&mut self, proto: &[f32], k: usize) -> Result<Vec<Vec<f32>>, ActionSpaceError> {
        if proto.len() != self.dim {
            return Err(ActionSpaceError::Dim { expected: self.dim, got: proto.len() });
        }
        if k == 0 {
            return Err(ActionSpaceError::ZeroK);
        }
        let q: Vec<f32> =
            proto.iter().zip(&self.low).zip(&self.span).map(|((p, l), s)| (p - l) / s).collect();
        self.scratch.clear();
        for (i, u) in self.unit.chunks(self.dim).enumerate() {
            let d: f32 = u.iter().zip(&q).map(|(a, b)| (a - b) * (a - b)).sum();
            self.scratch.push((d, i as u32));
        }
        let k = k.min(self.scratch.len());
        let by_distance = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if k < self.scratch.len() {
            self.scratch.select_nth_unstable_by(k - 1, by_distance);
        }
        self.scratch[..k].sort_unstable_by(by_distance);
        Ok(self.scratch[..k]
            .iter()
            .map(|&(_, i)| {
                let i = i as usize;
                self.to_box(&self.unit[i * self.dim..(i + 1) * self.dim])
            })
            .collect())
    }

    fn version(&self) -> u64 {
        0
    }

    fn len(&self) -> usize {
        self.unit.len() / self.dim
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_d_grid_spans_the_box_and_includes_zero() {
        let g = UniformGrid::new(&[-10.0], &[10.0], &[255]).unwrap();
        assert_eq!(g.len(), 255);
        let pts = g.points();
        assert_eq!(pts[0], vec![-10.0]);
        assert_eq!(pts[254], vec![10.0]);
        assert!(pts[127][0].abs() < 1e-6, "{:?}", pts[127]);
    }

    #[test]
    fn nearest_matches_brute_force_sorting() {
        let mut g = UniformGrid::new(&[-10.0, -5.0], &[10.0, 5.0], &[9, 7]).unwrap();
        let proto = [1.3, -0.7];
        let got = g.nearest(&proto, 5).unwrap();
        let mut all = g.points();
        // Unit-cube distance: x spans 20, y spans 10.
        let d =
            |p: &Vec<f32>| ((p[0] - proto[0]) / 20.0).powi(2) + ((p[1] - proto[1]) / 10.0).powi(2);
        all.sort_by(|a, b| d(a).total_cmp(&d(b)));
        assert_eq!(got, all[..5].to_vec());
        assert!(d(&got[0]) <= d(&got[4]));
    }

    #[test]
    fn k_larger_than_set_returns_everything() {
        let mut g = UniformGrid::new(&[0.0], &[1.0], &[3]).unwrap();
        assert_eq!(g.nearest(&[0.9], 10).unwrap(), vec![vec![1.0], vec![0.5], vec![0.0]]);
    }

    #[test]
    fn rejects_bad_input() {
        let mut g = UniformGrid::new(&[0.0], &[1.0], &[3]).unwrap();
        assert_eq!(g.nearest(&[0.0, 1.0], 1), Err(ActionSpaceError::Dim { expected: 1, got: 2 }));
        assert_eq!(g.nearest(&[0.0], 0), Err(ActionSpaceError::ZeroK));
        assert!(UniformGrid::new(&[1.0], &[0.0], &[3]).is_err());
        assert!(UniformGrid::new(&[0.0], &[1.0], &[0]).is_err());
    }

    #[test]
    fn with_size_splits_points_evenly_over_axes() {
        let g = UniformGrid::with_size(&[-1.0, -1.0], &[1.0, 1.0], 255).unwrap();
        assert_eq!(g.len(), 16 * 16);
        let g = UniformGrid::with_size(&[-1.0], &[1.0], 63).unwrap();
        assert_eq!(g.len(), 63);
    }
}
