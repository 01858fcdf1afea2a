//! The soak (`adaspace loadtest --soak`): S adapting streams for the whole duration,
//! their latencies counted per interval in a log-linear histogram (a soak's hundreds of
//! millions of requests do not fit in memory as a list), the server's memory and the
//! machine's load sampled at every interval's end, and the verdict the command exits
//! with.

use std::time::{Duration, Instant};

use serde::Serialize;

use super::{
    nearest_stream, requests, set_auto, swaps, Budget, Client, LoadtestArgs, LoadtestError, Report,
};

/// One reported interval of a soak.
#[derive(Debug, Clone, Serialize)]
pub struct Interval {
    /// Seconds since the soak started, at the interval's end.
    pub end_s: f64,
    pub requests: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Adaptations and swaps in the interval.
    pub adaptations: u64,
    pub swaps: u64,
    /// The server's VmRSS at the interval's end (with `--server-pid`).
    pub rss_mib: Option<f64>,
    /// Of which private memory (RssAnon): the heap, where a leak would show.
    pub rss_anon_mib: Option<f64>,
    /// The machine's 1-minute load average at the interval's end.
    pub load1: Option<f64>,
}

/// A soak's figures and verdict.
#[derive(Debug, Clone, Serialize)]
pub struct Soak {
    pub streams: usize,
    pub seconds: f64,
    /// Always 0 in a finished soak: the first error ends the run with that error.
    pub errors: u64,
    pub rss_start_mib: Option<f64>,
    /// RSS after the first interval (the warm-up).
    pub rss_warm_mib: Option<f64>,
    pub rss_max_after_warm_mib: Option<f64>,
    /// `rss_max_after_warm / rss_warm - 1`: the verdict's figure.
    pub rss_growth: Option<f64>,
    /// The same for RssAnon alone (reported, not judged).
    pub rss_anon_growth: Option<f64>,
    /// The largest interval p99 over the first interval's.
    pub p99_ratio: f64,
    pub intervals: Vec<Interval>,
    /// Every criterion broken, empty when the soak passed.
    pub failures: Vec<String>,
}

/// Latencies of one soak interval in log-linear buckets: exact below 64 ns, then 64
/// buckets per power of two (at most 1/64 = 1.6% wide). Shared by every stream: one
/// relaxed increment per request, nothing kept per request.
struct Histogram {
    counts: Vec<std::sync::atomic::AtomicU64>,
}

impl Histogram {
    const SUB: u32 = 6;
    const BUCKETS: usize = 64 + (64 - Self::SUB as usize) * 64;

    fn new() -> Self {
        Self { counts: (0..Self::BUCKETS).map(|_| 0.into()).collect() }
    }

    fn index(ns: u64) -> usize {
        if ns < 64 {
            return ns as usize;
        }
        let e = 63 - ns.leading_zeros();
        let m = (ns >> (e - Self::SUB)) & 63;
        64 + (e - Self::SUB) as usize * 64 + m as usize
    }

    /// The middle of bucket `i`, in nanoseconds.
    fn value(i: usize) -> f64 {
        if i < 64 {
            return i as f64;
        }
        let (e, m) = ((i - 64) / 64 + Self::SUB as usize, (i - 64) % 64);
        let width = 1u64 << (e - Self::SUB as usize);
        ((64 + m as u64) * width) as f64 + width as f64 / 2.0
    }

    fn record(&self, ns: u64) {
        self.counts[Self::index(ns)].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    /// (count, p50, p99, max), microseconds.
    fn summary(&self) -> (u64, f64, f64, f64) {
        let counts: Vec<u64> =
            self.counts.iter().map(|c| c.load(std::sync::atomic::Ordering::Relaxed)).collect();
        let total: u64 = counts.iter().sum();
        let at = |p: f64| {
            let rank = ((total as f64 * p).ceil() as u64).clamp(1, total.max(1));
            let mut seen = 0;
            for (i, c) in counts.iter().enumerate() {
                seen += c;
                if seen >= rank {
                    return Self::value(i) / 1000.0;
                }
            }
            0.0
        };
        let max = counts.iter().rposition(|&c| c > 0).map_or(0.0, |i| Self::value(i) / 1000.0);
        (
            total,
            if total == 0 { 0.0 } else { at(0.5) },
            if total == 0 { 0.0 } else { at(0.99) },
            max,
        )
    }
}

/// The per-interval histograms of a soak; a latency counts in the interval its request
/// was sent in.
pub(super) struct Intervals {
    start: Instant,
    every: Duration,
    hists: Vec<Histogram>,
}

impl Intervals {
    pub(super) fn record(&self, sent: Instant, ns: u64) {
        let i = (sent.duration_since(self.start).as_secs_f64() / self.every.as_secs_f64()) as usize;
        self.hists[i.min(self.hists.len() - 1)].record(ns);
    }
}

/// The server's memory from `/proc/PID/status`, MiB: (VmRSS, RssAnon). RssAnon is the
/// heap and other private memory; the rest of VmRSS is mostly the binary's own pages,
/// which grow as code paths first run and never leak.
fn rss_mib(pid: u32) -> Result<(f64, f64), LoadtestError> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .map_err(|source| LoadtestError::Rss { pid, cause: source })?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map(|kb| kb / 1024.0)
            .ok_or_else(|| LoadtestError::Rss {
                pid,
                cause: std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("no {name} line"),
                ),
            })
    };
    Ok((field("VmRSS:")?, field("RssAnon:")?))
}

/// The 1-minute load average, to read latencies by: the machine may be shared.
fn load1() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split(' ').next()?.parse().ok()
}

/// The soak's figures and verdict from its intervals.
fn judge(
    args: &LoadtestArgs,
    seconds: f64,
    rss_start: Option<f64>,
    intervals: Vec<Interval>,
) -> Soak {
    let rss_warm = intervals.first().and_then(|i| i.rss_mib);
    let rss_max = intervals.iter().skip(1).filter_map(|i| i.rss_mib).reduce(f64::max);
    let rss_growth = rss_warm.zip(rss_max).map(|(w, m)| m / w - 1.0);
    let anon_warm = intervals.first().and_then(|i| i.rss_anon_mib);
    let anon_max = intervals.iter().skip(1).filter_map(|i| i.rss_anon_mib).reduce(f64::max);
    let rss_anon_growth = anon_warm.zip(anon_max).map(|(w, m)| m / w - 1.0);
    let first_p99 = intervals.first().map_or(0.0, |i| i.p99_us);
    let worst = intervals.iter().map(|i| i.p99_us).fold(0.0, f64::max);
    let p99_ratio = if first_p99 > 0.0 { worst / first_p99 } else { 0.0 };
    let mut failures = Vec::new();
    if let Some(g) = rss_growth {
        if g > args.max_rss_growth {
            failures.push(format!(
                "RSS grew {:.1}% after the warm-up ({:.1} -> {:.1} MiB), over --max-rss-growth {}",
                g * 100.0,
                rss_warm.unwrap_or_default(),
                rss_max.unwrap_or_default(),
                args.max_rss_growth
            ));
        }
    }
    if args.max_p99_ratio > 0.0 && p99_ratio > args.max_p99_ratio {
        failures.push(format!(
            "an interval's p99 is {p99_ratio:.2}x the first interval's ({worst:.0} vs {first_p99:.0} µs), over --max-p99-ratio {}",
            args.max_p99_ratio
        ));
    }
    if intervals.iter().any(|i| i.requests == 0) {
        failures.push("an interval answered no request".into());
    }
    Soak {
        streams: args.streams,
        seconds,
        errors: 0,
        rss_start_mib: rss_start,
        rss_warm_mib: rss_warm,
        rss_max_after_warm_mib: rss_max,
        rss_growth,
        rss_anon_growth,
        p99_ratio,
        intervals,
        failures,
    }
}

/// The soak's verdict as the command's result: an error naming every broken criterion.
pub fn verdict(report: &Report) -> Result<(), LoadtestError> {
    match &report.soak {
        Some(s) if !s.failures.is_empty() => Err(LoadtestError::Soak(s.failures.join("; "))),
        _ => Ok(()),
    }
}

/// `--soak`: S adapting streams for the whole duration, sampled every interval.
pub(super) async fn run(
    args: &LoadtestArgs,
    clients: &[Client],
    control: &mut Client,
    id: &str,
) -> Result<Soak, LoadtestError> {
    let s = args.streams;
    let period = (8 * args.adapt_every * args.dims as u64) as f64;
    let pools: Vec<_> =
        (0..s).map(|i| requests(i as u64, args.dims, args.batch, args.k, id, 512)).collect();
    set_auto(control, id, args.adapt_every).await?;
    let rss_start = args.server_pid.map(rss_mib).transpose()?.map(|r| r.0);
    let every = Duration::from_secs_f64(args.interval);
    let n = (args.duration / args.interval).ceil() as usize;
    let started = Instant::now();
    let iv = std::sync::Arc::new(Intervals {
        start: started,
        every,
        hists: (0..n).map(|_| Histogram::new()).collect(),
    });
    let budget = std::sync::Arc::new(Budget {
        until: started + Duration::from_secs_f64(args.duration),
        max_requests: u64::MAX,
        used: 0.into(),
    });
    let mut tasks = tokio::task::JoinSet::new();
    for i in 0..s {
        let (c, b, iv) = (clients[i % clients.len()].clone(), budget.clone(), iv.clone());
        tasks.spawn(nearest_stream(c, pools[i].clone(), b, s, period, Some(iv)));
    }
    // Sample at every interval's end while the streams run; a stream that fails ends
    // the soak at once with its error.
    let mut intervals = Vec::with_capacity(n);
    let mut last = swaps(control, id).await?;
    let duration = Duration::from_secs_f64(args.duration);
    for i in 0..n {
        let end = started + every.mul_f64((i + 1) as f64).min(duration);
        let sleep = tokio::time::sleep_until(end.into());
        tokio::pin!(sleep);
        loop {
            tokio::select! {
                () = &mut sleep => break,
                Some(done) = tasks.join_next() => {
                    done.map_err(|e| LoadtestError::Task(e.to_string()))??;
                }
            }
        }
        let rss = args.server_pid.map(rss_mib).transpose()?;
        let now = swaps(control, id).await?;
        let (requests, p50, p99, max) = iv.hists[i].summary();
        intervals.push(Interval {
            end_s: started.elapsed().as_secs_f64(),
            requests,
            p50_us: p50,
            p99_us: p99,
            max_us: max,
            adaptations: now.1 - last.1,
            swaps: now.0 - last.0,
            rss_mib: rss.map(|r| r.0),
            rss_anon_mib: rss.map(|r| r.1),
            load1: load1(),
        });
        last = now;
    }
    while let Some(done) = tasks.join_next().await {
        done.map_err(|e| LoadtestError::Task(e.to_string()))??;
    }
    Ok(judge(args, started.elapsed().as_secs_f64(), rss_start, intervals))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_histogram_is_within_its_bucket_width() {
        let h = Histogram::new();
        for ns in 1..=100_000u64 {
            h.record(ns * 1000);
        }
        let (n, p50, p99, max) = h.summary();
        assert_eq!(n, 100_000);
        for (got, want) in [(p50, 50_000.0), (p99, 99_000.0), (max, 100_000.0)] {
            assert!((got - want).abs() / want < 1.0 / 64.0, "{got} vs {want}");
        }
        // Every value lands in the bucket whose range holds it.
        for ns in [0, 1, 63, 64, 65, 127, 128, 1 << 20, (1 << 20) + 12345, u64::MAX / 3] {
            let i = Histogram::index(ns);
            let mid = Histogram::value(i);
            assert!((mid - ns as f64).abs() <= (ns as f64 / 64.0).max(0.5), "{ns}: {mid}");
        }
        assert_eq!(Histogram::index(u64::MAX), Histogram::BUCKETS - 1);
    }

    #[test]
    fn the_soak_verdict_names_what_broke() {
        let args = LoadtestArgs {
            target: String::new(),
            streams: 2,
            batch: 1,
            k: 1,
            dims: 1,
            size: 3,
            duration: 3.0,
            adapt_every: 10,
            max_requests: 1,
            dial: crate::dial::DialArgs::default(),
            json: false,
            soak: true,
            interval: 1.0,
            server_pid: Some(1),
            max_rss_growth: 0.1,
            max_p99_ratio: 1.5,
        };
        let iv = |p99_us, rss| Interval {
            end_s: 0.0,
            requests: 10,
            p50_us: 1.0,
            p99_us,
            max_us: p99_us,
            adaptations: 1,
            swaps: 1,
            rss_mib: Some(rss),
            rss_anon_mib: Some(rss / 2.0),
            load1: None,
        };
        let ok =
            judge(&args, 3.0, Some(8.0), vec![iv(100.0, 20.0), iv(140.0, 21.0), iv(90.0, 21.9)]);
        assert!(ok.failures.is_empty(), "{:?}", ok.failures);
        assert!((ok.rss_growth.unwrap() - 0.095).abs() < 1e-9);
        let bad = judge(&args, 3.0, Some(8.0), vec![iv(100.0, 20.0), iv(160.0, 23.0)]);
        assert_eq!(bad.failures.len(), 2, "{:?}", bad.failures);
        assert!(bad.failures[0].contains("RSS grew 15.0%"), "{:?}", bad.failures);
        assert!(bad.failures[1].contains("1.60x"), "{:?}", bad.failures);
    }
}
