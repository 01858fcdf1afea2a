//! The Prometheus endpoint of the real binary: every family an ops dashboard needs is
//! there from the start (counters at 0), per-RPC counts carry the gRPC code, batch sizes
//! fall in power-of-two buckets, per-session gauges follow the registry (gone on delete,
//! capped in number), draining shows while it lasts, and every scrape is a valid
//! exposition (checked by [`Exposition::parse`], promtool's rules). Scrapes are also
//! answered in full while other clients hold connections open without ever finishing a
//! request, and the server closes those connections at its header read timeout.

use std::{
    collections::{BTreeMap, HashMap},
    time::Instant,
};

use adaspace_proto::v1 as pb;
use tonic::Code;

use tokio::{
    io::{AsyncReadExt, AsyncWriteExt},
    net::TcpStream,
};

use adaspace_server::telemetry::{CONNECTION_TIMEOUT, HEADER_READ_TIMEOUT};

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "waits out the 10 s header read timeout: scripts/test-all runs it with --ignored"]
async fn clients_that_never_send_a_request_neither_block_scrapes_nor_stay_connected() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    c.create_session(spec(vec![0.0], vec![1.0], 7, OFF, 0)).await.unwrap();
    let addr = server.metrics_addr();
    // Silent connections, and ones that stop in the middle of the request head.
    let opened = Instant::now();
    let mut stalled = Vec::new();
    for i in 0..16 {
        let mut conn = TcpStream::connect(addr).await.unwrap();
        if i % 2 == 1 {
            conn.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n").await.unwrap();
        }
        stalled.push(conn);
    }

    // Meanwhile every scrape gets the whole exposition...
    for _ in 0..3 {
        let metrics = scrape(addr).await;
        assert!(metrics.contains("content-type: text/plain; version=0.0.4"), "{metrics}");
        assert_eq!(metric_value(&metrics, "adaspace_sessions"), 1.0);
    }
    // ...while the stalled connections are still open and unanswered.
    for (i, conn) in stalled.iter().enumerate() {
        let err = conn.try_read(&mut [0; 64]).unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::WouldBlock, "connection {i}");
    }

    // The server drops the stalled connections: EOF (or a reset), not a response.
    for (i, mut conn) in stalled.into_iter().enumerate() {
        let mut got = Vec::new();
        let read = guard("stalled connection closed", conn.read_to_end(&mut got)).await;
        assert!(read.is_err() || !got.starts_with(b"HTTP/1.1 200"), "connection {i}: {got:?}");
    }
    // By the header read timeout, not the connection one (nor anything else).
    let waited = opened.elapsed();
    assert!(
        waited >= HEADER_READ_TIMEOUT && waited < CONNECTION_TIMEOUT,
        "closed after {waited:?}"
    );
}

/// One scrape, parsed and checked the way `promtool check metrics` checks one: names and
/// label syntax, one HELP and one TYPE per family before its samples, no series twice,
/// counters named `_total`, and every histogram series with ascending `le` buckets,
/// cumulative counts, a `+Inf` bucket equal to its `_count`, and a `_sum`.
#[derive(Debug, Default)]
struct Exposition {
    /// Family name -> type.
    types: HashMap<String, String>,
    /// `name{k="v",...}` with labels sorted -> value.
    samples: BTreeMap<String, f64>,
}

fn valid_name(n: &str) -> bool {
    let mut c = n.chars();
    c.next().is_some_and(|f| f.is_ascii_alphabetic() || f == '_' || f == ':')
        && c.all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == ':')
}

/// `k="v",k2="v2"` (escapes unescaped), or an error naming what is wrong.
fn parse_labels(s: &str) -> Result<Vec<(String, String)>, String> {
    let mut out = Vec::new();
    let mut rest = s;
    while !rest.is_empty() {
        let eq = rest.find('=').ok_or("label without =")?;
        let key = &rest[..eq];
        if !valid_name(key) || key.starts_with("__") {
            return Err(format!("bad label name {key:?}"));
        }
        let mut chars = rest[eq + 1..].char_indices();
        if chars.next().map(|c| c.1) != Some('"') {
            return Err(format!("label {key} value not quoted"));
        }
        let mut value = String::new();
        let mut end = None;
        while let Some((i, ch)) = chars.next() {
            match ch {
                '\\' => match chars.next().map(|c| c.1) {
                    Some('n') => value.push('\n'),
                    Some(e @ ('\\' | '"')) => value.push(e),
                    other => return Err(format!("bad escape {other:?}")),
                },
                '"' => {
                    end = Some(eq + 1 + i + 1);
                    break;
                }
                c => value.push(c),
            }
        }
        let end = end.ok_or("unterminated label value")?;
        out.push((key.to_owned(), value));
        rest = &rest[end..];
        rest = rest.strip_prefix(',').unwrap_or(rest);
    }
    Ok(out)
}

impl Exposition {
    fn parse(text: &str) -> Result<Self, String> {
        let mut e = Self::default();
        let mut helps = std::collections::HashSet::new();
        let mut sampled = std::collections::HashSet::new();
        for (no, line) in text.lines().enumerate() {
            let err = |m: String| format!("line {}: {m}: {line:?}", no + 1);
            if line.is_empty() {
                continue;
            }
            if let Some(c) = line.strip_prefix("# ") {
                let mut parts = c.splitn(3, ' ');
                let (kw, name, rest) = (parts.next(), parts.next(), parts.next());
                let name = name.ok_or_else(|| err("comment without a name".into()))?.to_owned();
                if sampled.contains(&name) {
                    return Err(err("HELP/TYPE after the family's samples".into()));
                }
                match kw {
                    Some("HELP") if !helps.insert(name.clone()) => {
                        return Err(err("second HELP".into()));
                    }
                    Some("TYPE") => {
                        let t = rest.unwrap_or("").to_owned();
                        if !["counter", "gauge", "histogram", "summary", "untyped"]
                            .contains(&t.as_str())
                        {
                            return Err(err(format!("unknown type {t}")));
                        }
                        if t == "counter" && !name.ends_with("_total") {
                            return Err(err("a counter's name must end in _total".into()));
                        }
                        if e.types.insert(name, t).is_some() {
                            return Err(err("second TYPE".into()));
                        }
                    }
                    _ => {}
                }
                continue;
            }
            let (series, value) = line.rsplit_once(' ').ok_or_else(|| err("no value".into()))?;
            let value: f64 = match value {
                "+Inf" => f64::INFINITY,
                "-Inf" => f64::NEG_INFINITY,
                v => v.parse().map_err(|_| err(format!("bad value {v:?}")))?,
            };
            let (name, labels) = match series.split_once('{') {
                Some((n, l)) => {
                    let l = l.strip_suffix('}').ok_or_else(|| err("unclosed {".into()))?;
                    (n, parse_labels(l).map_err(err)?)
                }
                None => (series, Vec::new()),
            };
            if !valid_name(name) {
                return Err(err("bad metric name".into()));
            }
            let family = ["_bucket", "_sum", "_count"]
                .iter()
                .find_map(|s| {
                    let f = name.strip_suffix(s)?;
                    (e.types.get(f).map(String::as_str) == Some("histogram")).then_some(f)
                })
                .unwrap_or(name);
            if !e.types.contains_key(family) || !helps.contains(family) {
                return Err(err(format!("sample of {family} before its TYPE and HELP")));
            }
            sampled.insert(family.to_owned());
            let mut labels = labels;
            labels.sort();
            let key = key(name, &labels);
            if e.samples.insert(key.clone(), value).is_some() {
                return Err(err(format!("series {key} twice")));
            }
        }
        e.check_histograms()?;
        Ok(e)
    }

    fn check_histograms(&self) -> Result<(), String> {
        for (family, _) in self.types.iter().filter(|(_, t)| *t == "histogram") {
            // Bucket series grouped by their labels without `le`.
            let mut groups: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
            for (k, v) in self.samples.range(format!("{family}_bucket")..) {
                let Some(labels) = k.strip_prefix(&format!("{family}_bucket")) else { break };
                let ls = parse_labels(labels.trim_start_matches('{').trim_end_matches('}'))?;
                let le = ls.iter().find(|(k, _)| k == "le").ok_or(format!("{k}: no le"))?;
                let le: f64 = if le.1 == "+Inf" { f64::INFINITY } else { le.1.parse().unwrap() };
                let rest: Vec<_> = ls.iter().filter(|(k, _)| k != "le").cloned().collect();
                groups.entry(key("", &rest)).or_default().push((le, *v));
            }
            for (labels, mut buckets) in groups {
                buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
                if buckets.windows(2).any(|w| w[1].1 < w[0].1) {
                    return Err(format!("{family}{labels}: buckets not cumulative {buckets:?}"));
                }
                let inf = buckets.last().filter(|b| b.0.is_infinite()).map(|b| b.1);
                let count = self.samples.get(&format!("{family}_count{labels}")).copied();
                if inf.is_none() || inf != count {
                    return Err(format!("{family}{labels}: +Inf bucket {inf:?}, count {count:?}"));
                }
                if !self.samples.contains_key(&format!("{family}_sum{labels}")) {
                    return Err(format!("{family}{labels}: no _sum"));
                }
            }
        }
        Ok(())
    }

    /// The value of one series (`labels` in any order), if present.
    fn get(&self, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
        let mut ls: Vec<(String, String)> =
            labels.iter().map(|(k, v)| ((*k).to_owned(), (*v).to_owned())).collect();
        ls.sort();
        self.samples.get(&key(name, &ls)).copied()
    }

    fn value(&self, name: &str, labels: &[(&str, &str)]) -> f64 {
        self.get(name, labels).unwrap_or_else(|| panic!("no series {name} {labels:?}"))
    }

    /// Series of `name` (exactly that sample name).
    fn series(&self, name: &str) -> Vec<(&String, f64)> {
        self.samples
            .iter()
            .filter(|(k, _)| k.split('{').next() == Some(name))
            .map(|(k, v)| (k, *v))
            .collect()
    }
}

fn key(name: &str, labels: &[(String, String)]) -> String {
    if labels.is_empty() {
        return name.to_owned();
    }
    let inner: Vec<String> = labels.iter().map(|(k, v)| format!("{k}={v:?}")).collect();
    format!("{name}{{{}}}", inner.join(","))
}

async fn parsed(server: &Server) -> Exposition {
    let text = scrape(server.metrics_addr()).await;
    let body = text.split_once("\r\n\r\n").expect("a head and a body").1;
    Exposition::parse(body).unwrap_or_else(|e| panic!("invalid exposition: {e}\n{body}"))
}

#[test]
fn the_exposition_check_refuses_what_promtool_refuses() {
    let ok = "# HELP a_total x\n# TYPE a_total counter\na_total{k=\"v\\\"\"} 1\n";
    assert_eq!(Exposition::parse(ok).unwrap().value("a_total", &[("k", "v\"")]), 1.0);
    let hist = |inf: &str| {
        format!(
            "# HELP h x\n# TYPE h histogram\nh_bucket{{le=\"1\"}} 2\nh_bucket{{le=\"+Inf\"}} {inf}\n\
             h_sum 3\nh_count 3\n"
        )
    };
    assert!(Exposition::parse(&hist("3")).is_ok());
    for bad in [
        "# HELP a x\n# TYPE a counter\na 1\n".to_owned(),
        "# TYPE a_total counter\na_total 1\n".to_owned(),
        "# HELP a_total x\n# TYPE a_total counter\na_total 1\na_total 2\n".to_owned(),
        "# HELP g x\n# TYPE g gauge\ng{k=v} 1\n".to_owned(),
        "# HELP g x\n# TYPE g gauge\n1g 1\n".to_owned(),
        "# HELP g x\n# TYPE g gauge\ng one\n".to_owned(),
        "# HELP g x\n# TYPE g gauge\ng 1\n# HELP g y\n".to_owned(),
        hist("2"),
        hist("1"),
    ] {
        assert!(Exposition::parse(&bad).is_err(), "accepted {bad:?}");
    }
}

/// Every family a dashboard or alert rule may query, present on a fresh server.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fresh_server_exposes_every_counter_at_zero_and_its_build_and_process() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let m = parsed(&server).await;
    for name in [
        "adaspace_queries_total",
        "adaspace_recorded_samples_total",
        "adaspace_swaps_total",
        "adaspace_refused_swaps_total",
        "adaspace_persist_failures_total",
    ] {
        assert_eq!(m.value(name, &[]), 0.0, "{name}");
    }
    assert_eq!(m.value("adaspace_adaptations_total", &[("trigger", "auto")]), 0.0);
    assert_eq!(m.value("adaspace_requests_total", &[("outcome", "error")]), 0.0);
    let nearest = [
        ("service", "adaspace.v1.ActionSpace"),
        ("method", "NearestActions"),
        ("type", "bidi_stream"),
        ("code", "OK"),
    ];
    assert_eq!(m.value("adaspace_grpc_requests_total", &nearest), 0.0);
    let streams = [("service", "adaspace.v1.ActionSpace"), ("method", "WatchActionSet")];
    assert_eq!(m.value("adaspace_grpc_open_streams", &streams), 0.0);
    // Every ActionSpace method has its OK series.
    let methods = m
        .series("adaspace_grpc_requests_total")
        .into_iter()
        .filter(|(k, _)| k.contains("adaspace.v1.ActionSpace"))
        .count();
    assert_eq!(methods, 16);
    for (name, v) in [("adaspace_sessions", 0.0), ("adaspace_draining", 0.0)] {
        assert_eq!(m.value(name, &[]), v, "{name}");
    }
    assert_eq!(m.value("adaspace_last_swap_timestamp_seconds", &[]), 0.0);
    let build = m.series("adaspace_build_info");
    assert_eq!(build.len(), 1, "{build:?}");
    assert!(build[0].0.contains(&format!("version=\"{}\"", env!("CARGO_PKG_VERSION"))));
    assert_eq!(build[0].1, 1.0);
    assert!(m.value("process_resident_memory_bytes", &[]) > 1e6);
    assert!(m.value("process_open_fds", &[]) >= 3.0);
    assert!(m.value("process_start_time_seconds", &[]) > 1.7e9);
    assert!(m.get("process_cpu_seconds_total", &[]).is_some());
    assert_eq!(m.types.get("adaspace_session_version").map(String::as_str), Some("gauge"));
    assert_eq!(m.value("adaspace_session_series_omitted", &[]), 0.0);
}

fn rpc_labels(method: &str, code: &str) -> [(&'static str, String); 4] {
    let kind = match method {
        "NearestActions" | "Ping" => "bidi_stream",
        "WatchActionSet" => "server_stream",
        _ => "unary",
    };
    [
        ("service", "adaspace.v1.ActionSpace".to_owned()),
        ("method", method.to_owned()),
        ("type", kind.to_owned()),
        ("code", code.to_owned()),
    ]
}

fn calls(m: &Exposition, method: &str, code: &str) -> f64 {
    let labels = rpc_labels(method, code);
    let ls: Vec<(&str, &str)> = labels.iter().map(|(k, v)| (*k, v.as_str())).collect();
    m.get("adaspace_grpc_requests_total", &ls).unwrap_or(0.0)
}

/// Scrapes until `done` holds (the server records a stream's end just after the client
/// sees it), under the hang guard.
async fn scrape_until(server: &Server, done: impl Fn(&Exposition) -> bool) -> Exposition {
    guard("the scrape to show it", async {
        loop {
            let m = parsed(server).await;
            if done(&m) {
                return m;
            }
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rpcs_are_counted_by_method_and_code_and_sessions_get_their_own_series() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let named = c
        .create_session(pb::CreateSessionRequest {
            name: "arm".into(),
            ..spec(vec![-2.0, 0.0], vec![2.0, 10.0], 85, MANUAL, 0)
        })
        .await
        .unwrap()
        .into_inner();
    let unnamed =
        c.create_session(spec(vec![0.0], vec![1.0], 7, OFF, 0)).await.unwrap().into_inner();
    let missing = "00000000-0000-4000-8000-000000000000";
    let err = c.get_stats(pb::GetStatsRequest { session_id: missing.into() }).await.unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    let err = c.get_stats(pb::GetStatsRequest { session_id: "x".into() }).await.unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);

    // One batch of 256 rows and one of 3, on one open stream.
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(7);
    let mut stream = Stream::open(&mut c).await;
    let resp = stream.ask(query(&named.id, cluster(&mut rng, &[1.0, 8.0], 0.5, 256), 4)).await;
    assert!(resp.error.is_none());
    stream.ask(query(&named.id, vec![0.0, 1.0, 0.5, 2.0, -1.0, 3.0], 1)).await;
    let m = parsed(&server).await;
    let open = [("service", "adaspace.v1.ActionSpace"), ("method", "NearestActions")];
    assert_eq!(m.value("adaspace_grpc_open_streams", &open), 1.0);
    let bucket = |m: &Exposition, le: &str| m.value("adaspace_batch_size_bucket", &[("le", le)]);
    assert_eq!((bucket(&m, "2"), bucket(&m, "4"), bucket(&m, "128")), (0.0, 1.0, 1.0));
    assert_eq!((bucket(&m, "256"), bucket(&m, "4096"), bucket(&m, "+Inf")), (2.0, 2.0, 2.0));
    assert!(m.get("adaspace_batch_size_bucket", &[("le", "8192")]).is_none());
    assert_eq!(m.value("adaspace_batch_size_sum", &[]), 259.0);

    assert_eq!(calls(&m, "CreateSession", "OK"), 2.0);
    assert_eq!(calls(&m, "GetStats", "NOT_FOUND"), 1.0);
    assert_eq!(calls(&m, "GetStats", "INVALID_ARGUMENT"), 1.0);
    assert_eq!(calls(&m, "NearestActions", "OK"), 0.0, "the stream is still open");
    let labels = rpc_labels("GetStats", "NOT_FOUND");
    let ls: Vec<(&str, &str)> = labels.iter().map(|(k, v)| (*k, v.as_str())).collect();
    assert_eq!(m.value("adaspace_grpc_request_seconds_count", &ls), 1.0);

    // Per session: labelled by name, or by id when unnamed; values as GetStats says.
    let st = stats(&mut c, &named.id).await;
    let arm = [("session", "arm")];
    assert_eq!(m.value("adaspace_session_version", &arm), 1.0);
    assert_eq!(m.value("adaspace_session_points", &arm), st.points as f64);
    assert_eq!(m.value("adaspace_session_buffer_fill", &arm), 259.0);
    assert_eq!(m.value("adaspace_session_queries_total", &arm), 259.0);
    assert_eq!(m.value("adaspace_session_resolution_p50", &arm), st.resolution_p50);
    assert_eq!(m.value("adaspace_session_reach_p50", &arm), st.reach_p50);
    assert!(st.resolution_p50 > 0.0 && st.reach_p50 > st.resolution_p50, "{st:?}");
    assert_eq!(m.value("adaspace_session_sample_mean_error", &arm), 0.0);
    let by_id = [("session", unnamed.id.as_str())];
    assert_eq!(m.value("adaspace_session_version", &by_id), 1.0);
    assert_eq!(m.value("adaspace_sessions", &[]), 2.0);

    // A swap: the session's error, version and swap time, and the server's swap time.
    let report = c
        .adapt(pb::AdaptRequest { session_id: named.id.clone(), max_iterations: 0 })
        .await
        .unwrap()
        .into_inner();
    assert!(report.swapped, "{report:?}");
    let st = stats(&mut c, &named.id).await;
    let m = parsed(&server).await;
    assert_eq!(m.value("adaspace_session_version", &arm), 2.0);
    assert_eq!(m.value("adaspace_session_sample_mean_error", &arm), st.last_mean_error);
    assert!(st.last_mean_error > 0.0);
    let swap_ms = st.last_swap_at.map(|t| t.seconds as f64 + t.nanos as f64 / 1e9).unwrap();
    let swapped_at = m.value("adaspace_session_last_swap_timestamp_seconds", &arm);
    assert!((swapped_at - swap_ms).abs() < 1e-3, "{swapped_at} vs {swap_ms}");
    assert_eq!(m.value("adaspace_last_swap_timestamp_seconds", &[]), swapped_at);
    assert_eq!(m.value("adaspace_swaps_total", &[]), 1.0);
    assert_eq!(m.value("adaspace_session_buffer_fill", &arm), 0.0);
    assert_eq!(calls(&m, "Adapt", "OK"), 1.0);
    // Adapt on an `off` session: FAILED_PRECONDITION.
    let err = c
        .adapt(pb::AdaptRequest { session_id: unnamed.id.clone(), max_iterations: 0 })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition);

    // The stream ends: counted OK, no longer open.
    stream.finish().await;
    let m = scrape_until(&server, |m| calls(m, "NearestActions", "OK") == 1.0).await;
    assert_eq!(m.value("adaspace_grpc_open_streams", &open), 0.0);
    assert_eq!(calls(&m, "Adapt", "FAILED_PRECONDITION"), 1.0);

    // Deleted: its series are gone from the next scrape.
    c.delete_session(pb::DeleteSessionRequest { session_id: named.id.clone() }).await.unwrap();
    let m = parsed(&server).await;
    assert!(m.get("adaspace_session_version", &arm).is_none());
    assert_eq!(m.series("adaspace_session_version").len(), 1);
    assert_eq!(m.value("adaspace_sessions", &[]), 1.0);
    assert_eq!(calls(&m, "DeleteSession", "OK"), 1.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn per_session_series_are_capped_and_never_duplicated() {
    use adaspace_server::telemetry::sessions::MAX_SESSION_SERIES;
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut ids = Vec::new();
    for _ in 0..MAX_SESSION_SERIES + 2 {
        let s = c.create_session(spec(vec![0.0], vec![1.0], 3, OFF, 0)).await.unwrap();
        ids.push(s.into_inner().id);
    }
    let m = parsed(&server).await;
    assert_eq!(m.series("adaspace_session_version").len(), MAX_SESSION_SERIES);
    assert_eq!(m.value("adaspace_session_series_omitted", &[]), 2.0);
    // The oldest sessions keep their series.
    assert!(m.get("adaspace_session_version", &[("session", &ids[0])]).is_some());
    assert!(m.get("adaspace_session_version", &[("session", ids.last().unwrap())]).is_none());

    // Room again; a session named after another's id does not duplicate that series.
    for id in &ids[..3] {
        c.delete_session(pb::DeleteSessionRequest { session_id: id.clone() }).await.unwrap();
    }
    let impostor =
        pb::CreateSessionRequest { name: ids[3].clone(), ..spec(vec![0.0], vec![1.0], 3, OFF, 0) };
    c.create_session(impostor).await.unwrap();
    // 64 live sessions: every one fits the cap, but the impostor's label is taken.
    let m = parsed(&server).await;
    assert_eq!(m.value("adaspace_sessions", &[]), MAX_SESSION_SERIES as f64);
    assert_eq!(m.series("adaspace_session_version").len(), MAX_SESSION_SERIES - 1);
    assert_eq!(m.value("adaspace_session_series_omitted", &[]), 1.0);
    assert!(m.get("adaspace_session_version", &[("session", &ids[3])]).is_some());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn draining_shows_in_the_metrics_while_it_lasts() {
    use tonic_health::pb::{health_client::HealthClient, HealthCheckRequest};
    let dir = temp_dir();
    // A long grace: the open health watch keeps the server draining until it is dropped.
    let server = Server::start(dir.path(), &["--shutdown-grace-secs", "120"]);
    let addr = server.metrics_addr();
    let mut health = HealthClient::new(server.channel().await);
    let mut watch =
        health.watch(HealthCheckRequest { service: String::new() }).await.unwrap().into_inner();
    let first = guard("health", watch.message()).await.unwrap().unwrap();
    assert_eq!(first.status, 1, "SERVING");
    assert_eq!(parsed(&server).await.value("adaspace_draining", &[]), 0.0);
    let watch_open = [("service", "grpc.health.v1.Health"), ("method", "Watch")];
    assert_eq!(parsed(&server).await.value("adaspace_grpc_open_streams", &watch_open), 1.0);
    server.send_sigterm();
    let next = guard("NOT_SERVING", watch.message()).await.unwrap().unwrap();
    assert_eq!(next.status, 2, "NOT_SERVING");
    let text = scrape(addr).await;
    let m = Exposition::parse(text.split_once("\r\n\r\n").unwrap().1).unwrap();
    assert_eq!(m.value("adaspace_draining", &[]), 1.0);
    drop(watch);
    assert!(server.wait().success());
}
