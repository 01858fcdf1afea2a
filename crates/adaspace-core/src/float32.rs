//! The float32 check of an action box, shared by the server's CreateSession validation
//! and the embedded mode's constructor: actions, proto-actions and the points of an
//! action set travel as float32, so a box float32 cannot carry is refused with the same
//! message on both sides. Also the number formatting those messages use.

/// A box float32 cannot carry: which bound, on which axis, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}[{axis}] = {got}: {why}")]
pub struct BeyondFloat32 {
    pub field: &'static str,
    pub axis: usize,
    /// The value as [`echo_f64`] shows it.
    pub got: String,
    pub why: String,
}

/// A client-supplied number as a message shows it: `Display` unless that is long
/// (`1e308` displays as 309 digits, `1e-300` as 302), then the shortest exponent form.
pub fn echo_f64(v: f64) -> String {
    let s = v.to_string();
    if s.len() <= 24 {
        s
    } else {
        format!("{v:e}")
    }
}

/// Refuses a box float32 cannot carry. Actions, proto-actions and the points of an
/// ActionSet travel as float32 on the hot path, so every bound must be a finite float32,
/// the width `high - low` must be finite in float32 too (or the farthest points answer as
/// infinities), and the box must not collapse in float32 (`1e-300..2e-300` is one value
/// there, so every action would be the same number).
///
/// The stricter rule, "the deepest cell (width / 2^max_depth) must stay above float32's
/// spacing at the box", is deliberately not enforced: at the default depth limit 24 even
/// the unit box is finer than float32 near 1 (2^-24 < 2^-23), so it would refuse the most
/// common box. The depth limit is a cap a tree rarely reaches; where it does, neighbouring
/// deepest points can send the same float32 action and their keys still tell them apart.
///
/// Non-finite values and wrong lengths are left to `Bounds::new`, which names them.
pub fn check_float32_box(low: &[f64], high: &[f64]) -> Result<(), BeyondFloat32> {
    let max = f32::MAX as f64;
    let beyond = |field, axis, v: f64| BeyondFloat32 {
        field,
        axis,
        got: echo_f64(v),
        why: format!("beyond float32 (|value| <= {max:e}), which actions travel as"),
    };
    for (axis, (&l, &h)) in low.iter().zip(high).enumerate() {
        if l.is_finite() && l.abs() > max {
            return Err(beyond("low", axis, l));
        }
        if h.is_finite() && h.abs() > max {
            return Err(beyond("high", axis, h));
        }
        if !(l.is_finite() && h.is_finite() && l < h) {
            continue;
        }
        let width = h as f32 - l as f32;
        if !width.is_finite() {
            return Err(BeyondFloat32 {
                field: "high",
                axis,
                got: echo_f64(h),
                why: format!(
                    "the width high - low = {} is beyond float32 (<= {max:e}), which actions \
                     travel as",
                    echo_f64(h - l)
                ),
            });
        }
        if width <= 0.0 {
            return Err(BeyondFloat32 {
                field: "high",
                axis,
                got: echo_f64(h),
                why: format!(
                    "low = {} and high are the same float32 value, which actions travel as",
                    echo_f64(l)
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn echoes_are_short() {
        assert_eq!(echo_f64(1e308), "1e308");
        assert_eq!(echo_f64(-1e-300), "-1e-300");
        assert_eq!(echo_f64(0.25), "0.25");
    }

    #[test]
    fn boxes_beyond_float32_name_axis_and_limit() {
        let msg = |low: &[f64], high: &[f64]| check_float32_box(low, high).unwrap_err().to_string();
        let why = "beyond float32 (|value| <= 3.4028234663852886e38), which actions travel as";
        assert_eq!(msg(&[-1e39], &[1e39]), format!("low[0] = -1e39: {why}"));
        assert_eq!(msg(&[0.0, 0.0], &[1.0, 1e308]), format!("high[1] = 1e308: {why}"));
        assert_eq!(
            msg(&[-3e38], &[3e38]),
            "high[0] = 3e38: the width high - low = 6e38 \
             is beyond float32 (<= 3.4028234663852886e38), which actions travel as"
        );
        assert_eq!(
            msg(&[1e-300], &[2e-300]),
            "high[0] = 2e-300: low = 1e-300 and high are the same float32 value, which \
             actions travel as"
        );
        let e = check_float32_box(&[0.0, 5.0], &[1.0, 5.0 + 1e-12]).unwrap_err();
        assert_eq!((e.field, e.axis), ("high", 1));
        // The largest float32 box passes, a tiny but float32-wide one too, and what
        // `Bounds::new` refuses itself (NaN, empty axes, ragged lengths) is left to it.
        check_float32_box(&[-1.5e38], &[1.5e38]).unwrap();
        check_float32_box(&[0.0], &[1e-30]).unwrap();
        check_float32_box(&[f64::NAN, 1.0], &[1.0, 0.0]).unwrap();
        check_float32_box(&[0.0, 0.0], &[1.0]).unwrap();
    }
}
