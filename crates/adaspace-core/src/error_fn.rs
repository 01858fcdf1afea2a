//! Error functions (thesis 4.1.5, 4.2.2): how a distance becomes error. The tree only
//! ever has squared distances at hand, so each function is evaluated from `d²` to save
//! a square root where it can.

use std::{fmt, str::FromStr};

use serde::{Deserialize, Serialize};

use crate::SpaceError;

/// `EF(d)`: direct `d`, square `d²`, square root `√d`, or a general power `d^p`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ErrorFn {
    Direct,
    Square,
    Sqrt,
    Power(f64),
}

impl Default for ErrorFn {
    /// Square: the thesis's recommendation for RL action spaces (a wider, shorter tree
    /// that saturates the K nearest neighbours less).
    fn default() -> Self {
        Self::Square
    }
}

impl ErrorFn {
    /// A validated general power.
    pub fn power(p: f64) -> Result<Self, SpaceError> {
        if p.is_finite() && p > 0.0 {
            Ok(Self::Power(p))
        } else {
            Err(SpaceError::Power { got: p })
        }
    }

    /// Re-checks a value that may have come from a snapshot or the wire.
    pub fn validate(self) -> Result<Self, SpaceError> {
        match self {
            Self::Power(p) => Self::power(p),
            other => Ok(other),
        }
    }

    /// `EF(d)` evaluated from `d²`.
    #[inline]
    pub fn of_squared(self, d2: f64) -> f64 {
        match self {
            Self::Direct => d2.sqrt(),
            Self::Square => d2,
            Self::Sqrt => d2.sqrt().sqrt(),
            Self::Power(p) => d2.powf(0.5 * p),
        }
    }

    /// `EF(d)`, evaluated from `d` itself (as the thesis's reference does, so the
    /// thesis mode sums the very same values).
    #[inline]
    pub fn of_distance(self, d: f64) -> f64 {
        match self {
            Self::Direct => d,
            Self::Square => d * d,
            Self::Sqrt => d.sqrt(),
            Self::Power(p) => d.powf(p),
        }
    }
}

impl FromStr for ErrorFn {
    type Err = SpaceError;

    /// `direct`, `square`, `sqrt` or `power:P`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "direct" => Ok(Self::Direct),
            "square" => Ok(Self::Square),
            "sqrt" => Ok(Self::Sqrt),
            _ => match s.strip_prefix("power:").map(str::parse::<f64>) {
                Some(Ok(p)) => Self::power(p),
                _ => Err(SpaceError::ErrorFnName { got: s.to_owned() }),
            },
        }
    }
}

impl fmt::Display for ErrorFn {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Direct => f.write_str("direct"),
            Self::Square => f.write_str("square"),
            Self::Sqrt => f.write_str("sqrt"),
            Self::Power(p) => write!(f, "power:{p}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_named_functions_are_powers() {
        for d in [0.0, 0.05, 0.3, 1.7] {
            let d2: f64 = d * d;
            assert!((ErrorFn::Direct.of_squared(d2) - d).abs() < 1e-12);
            assert!((ErrorFn::Square.of_squared(d2) - d * d).abs() < 1e-12);
            assert!((ErrorFn::Sqrt.of_squared(d2) - d.sqrt()).abs() < 1e-12);
            assert!((ErrorFn::Power(1.0).of_squared(d2) - d).abs() < 1e-12);
            assert!((ErrorFn::Power(3.0).of_distance(d) - d.powi(3)).abs() < 1e-12);
        }
    }

    #[test]
    fn parses_and_prints() {
        for s in ["direct", "square", "sqrt", "power:1.5"] {
            assert_eq!(s.parse::<ErrorFn>().unwrap().to_string(), s);
        }
        assert_eq!("power:0".parse::<ErrorFn>(), Err(SpaceError::Power { got: 0.0 }));
        assert!(matches!("cube".parse::<ErrorFn>(), Err(SpaceError::ErrorFnName { .. })));
        assert!(matches!("power:x".parse::<ErrorFn>(), Err(SpaceError::ErrorFnName { .. })));
    }
}
