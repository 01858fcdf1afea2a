//! The per-session gauges, written at scrape time straight from the registry.
//!
//! They are not kept in the metrics recorder, which cannot forget a series: a deleted
//! session's series would stay until restart. Rendered from the registry on each scrape,
//! a series exists exactly while its session does (gone from the first scrape after a
//! delete or an idle expiry), and there is nothing to keep in step.
//!
//! Cardinality is bounded: at most [`MAX_SESSION_SERIES`] sessions get series, the
//! oldest first (so a session's series never move to another as sessions come and go),
//! and `adaspace_session_series_omitted` says how many live sessions were left out. The
//! `session` label is the session's name, or its id when it has none; a name that equals
//! another session's id (or a name already used as a label) is counted as omitted rather
//! than exported twice under one label set.

use std::{collections::HashSet, fmt::Write, sync::Arc};

use adaspace_session::StatsView;

use crate::metric;

/// One live session as its per-session series see it.
pub trait MeteredSession: Send + Sync {
    /// The `session` label: the session's name, or its id when it has none.
    fn series_label(&self) -> &str;
    fn series_stats(&self) -> StatsView;
}

/// The live sessions a scrape renders (the session registry implements it): through
/// this, telemetry reads the sessions without depending on the session module, which
/// itself names metrics.
pub trait SessionList: Send + Sync {
    /// Every live session, oldest first (so a session's series never move to another).
    fn metered(&self) -> Vec<Arc<dyn MeteredSession>>;
}

/// Sessions that get per-session series at most (the default `--max-sessions` is 256).
pub const MAX_SESSION_SERIES: usize = 64;

/// One per-session family: name, type, help, and the value of a session.
struct Family {
    name: &'static str,
    kind: &'static str,
    help: &'static str,
    value: fn(&StatsView) -> f64,
}

const FAMILIES: &[Family] = &[
    Family {
        name: metric::SESSION_SAMPLE_MEAN_ERROR,
        kind: "gauge",
        help: "sample mean error of the session's serving set at its last adaptation (0 before the first)",
        value: |s| s.counters.last_mean_error,
    },
    Family {
        name: metric::SESSION_VERSION,
        kind: "gauge",
        help: "version of the session's serving action set",
        value: |s| s.version as f64,
    },
    Family {
        name: metric::SESSION_POINTS,
        kind: "gauge",
        help: "discrete actions in the session's serving set",
        value: |s| s.points as f64,
    },
    Family {
        name: metric::SESSION_BUFFER_FILL,
        kind: "gauge",
        help: "samples waiting in the session's buffer for the next adaptation",
        value: |s| s.buffer_fill as f64,
    },
    Family {
        name: metric::SESSION_BUFFER_CAPACITY,
        kind: "gauge",
        help: "capacity of the session's sample buffer",
        value: |s| s.buffer_capacity as f64,
    },
    Family {
        name: metric::SESSION_RESOLUTION_P50,
        kind: "gauge",
        help: "median unit-cube distance from recent proto-actions to their nearest action (0 before the first query)",
        value: |s| s.distances.resolution,
    },
    Family {
        name: metric::SESSION_REACH_P50,
        kind: "gauge",
        help: "median unit-cube distance from recent proto-actions to their K-th nearest action (0 before the first query)",
        value: |s| s.distances.reach,
    },
    Family {
        name: metric::SESSION_LAST_SWAP,
        kind: "gauge",
        help: "Unix time of the session's last swap, in seconds (0 = never swapped)",
        value: |s| s.counters.last_swap_at_ms as f64 / 1000.0,
    },
    Family {
        name: metric::SESSION_QUERIES,
        kind: "counter",
        help: "proto-actions the session has answered (over its whole life, restarts included)",
        value: |s| s.counters.queries as f64,
    },
    Family {
        name: metric::SESSION_SWAPS,
        kind: "counter",
        help: "action sets swapped into the session (over its whole life)",
        value: |s| s.counters.swaps as f64,
    },
];

/// Sets the gauges that sum over sessions from the sessions themselves, just before a
/// scrape renders them: `adaspace_buffer_fill` is the sum of the buffers' fills. Kept
/// in step by increments instead, it drifted from the buffers (an export's copy, an
/// import's samples, a deletion each had to remember it), and a scrape is the only
/// reader.
pub fn set_totals(registry: &dyn SessionList) {
    let buffered: u64 = registry.metered().iter().map(|s| s.series_stats().buffer_fill).sum();
    metrics::gauge!(metric::BUFFER_FILL).set(buffered as f64);
}

/// Appends the per-session families, and the omitted count, to `out` (an exposition).
pub fn render(registry: &dyn SessionList, out: &mut String) {
    let all = registry.metered();
    let mut taken = HashSet::new();
    let mut shown = Vec::with_capacity(all.len().min(MAX_SESSION_SERIES));
    for s in &all {
        if shown.len() == MAX_SESSION_SERIES {
            break;
        }
        let label = s.series_label();
        if taken.insert(label.to_owned()) {
            shown.push((escape(label), s.series_stats()));
        }
    }
    let omitted = all.len() - shown.len();
    for f in FAMILIES {
        let _ = writeln!(out, "# HELP {} {}", f.name, f.help);
        let _ = writeln!(out, "# TYPE {} {}", f.name, f.kind);
        for (label, stats) in &shown {
            let _ = writeln!(out, "{}{{session=\"{label}\"}} {}", f.name, number((f.value)(stats)));
        }
        out.push('\n');
    }
    let name = metric::SESSION_SERIES_OMITTED;
    let _ = writeln!(
        out,
        "# HELP {name} live sessions without per-session series (over the cap of \
         {MAX_SESSION_SERIES}, or a label already taken)\n# TYPE {name} gauge\n{name} {omitted}\n"
    );
}

/// A label value in the exposition format: backslash, double quote and newline escaped.
fn escape(v: &str) -> String {
    let mut out = String::with_capacity(v.len());
    for c in v.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '"' => out.push_str("\\\""),
            '\n' => out.push_str("\\n"),
            c => out.push(c),
        }
    }
    out
}

/// A sample value as Prometheus reads it (`NaN`, `+Inf`, `-Inf` spelt its way).
fn number(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "+Inf" } else { "-Inf" }.into()
    } else {
        v.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_values_and_numbers_use_the_exposition_syntax() {
        assert_eq!(escape(r#"a"b\c"#), r#"a\"b\\c"#);
        assert_eq!(escape("x\ny"), "x\\ny");
        assert_eq!(number(0.25), "0.25");
        assert_eq!(number(3.0), "3");
        assert_eq!(number(f64::INFINITY), "+Inf");
        assert_eq!(number(f64::NAN), "NaN");
    }
}
