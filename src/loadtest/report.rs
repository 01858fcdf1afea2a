//! The human-readable tables of a load test: one row per phase, or for a soak one row
//! per interval with the verdict under it. `--json` prints the [`Report`] instead.

use super::{Report, Soak};

/// The human-readable table.
pub fn render(r: &Report) -> String {
    if let Some(soak) = &r.soak {
        return render_soak(r, soak);
    }
    let mut s = format!(
        "adaspace loadtest {}: dims {} size {} K {} batch {} adapt_every {}\n{:<17} {:>7} {:>9} {:>13} {:>9} {:>9} {:>9} {:>9} {:>11}\n",
        r.target, r.dims, r.size, r.k, r.batch, r.adapt_every,
        "phase", "streams", "requests", "actions/s", "p50 µs", "p90 µs", "p99 µs", "max µs", "adapt/swap"
    );
    for p in &r.phases {
        s += &format!(
            "{:<17} {:>7} {:>9} {:>13.0} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>11}\n",
            p.name,
            p.streams,
            p.requests,
            p.proto_actions_per_sec,
            p.p50_us,
            p.p90_us,
            p.p99_us,
            p.max_us,
            format!("{}/{}", p.adaptations, p.swaps)
        );
    }
    s
}

fn render_soak(r: &Report, s: &Soak) -> String {
    let mib = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1}"));
    let mut out = format!(
        "adaspace loadtest --soak {}: {} streams, dims {} size {} K {} batch {} adapt_every {}, {:.0} s\n{:>7} {:>10} {:>9} {:>9} {:>9} {:>11} {:>9} {:>9} {:>6}\n",
        r.target, s.streams, r.dims, r.size, r.k, r.batch, r.adapt_every, s.seconds,
        "end s", "requests", "p50 µs", "p99 µs", "max µs", "adapt/swap", "RSS MiB", "anon MiB", "load1"
    );
    for i in &s.intervals {
        out += &format!(
            "{:>7.0} {:>10} {:>9.1} {:>9.1} {:>9.1} {:>11} {:>9} {:>9} {:>6}\n",
            i.end_s,
            i.requests,
            i.p50_us,
            i.p99_us,
            i.max_us,
            format!("{}/{}", i.adaptations, i.swaps),
            mib(i.rss_mib),
            mib(i.rss_anon_mib),
            i.load1.map_or("-".to_owned(), |l| format!("{l:.1}"))
        );
    }
    out += &format!(
        "errors {}; RSS start {} MiB, after warm-up {} MiB, max after {} MiB ({}; anon {}); p99 worst/first {:.2}x\n",
        s.errors,
        mib(s.rss_start_mib),
        mib(s.rss_warm_mib),
        mib(s.rss_max_after_warm_mib),
        s.rss_growth.map_or("-".to_owned(), |g| format!("{:+.1}%", g * 100.0)),
        s.rss_anon_growth.map_or("-".to_owned(), |g| format!("{:+.1}%", g * 100.0)),
        s.p99_ratio
    );
    out += &if s.failures.is_empty() {
        "soak: PASS\n".to_owned()
    } else {
        format!("soak: FAIL: {}\n", s.failures.join("; "))
    };
    out
}
