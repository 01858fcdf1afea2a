//! Metric names, every one the server records or renders. A leaf: it imports nothing, so
//! the sessions, the service and the telemetry that all name metrics depend on it and
//! not on each other. Latencies are seconds, as Prometheus convention has it.

/// Counter: proto-actions answered by NearestActions.
pub const QUERIES: &str = "adaspace_queries_total";
/// Counter: NearestActions requests answered, by outcome (`ok`, `error`).
pub const REQUESTS: &str = "adaspace_requests_total";
/// Histogram: server time per NearestActions request, decode to encode excluded.
pub const REQUEST_SECONDS: &str = "adaspace_request_seconds";
/// Histogram: proto-actions per NearestActions request.
pub const BATCH_SIZE: &str = "adaspace_batch_size";
/// Counter: proto-actions kept in a sample buffer for adaptation.
pub const RECORDED_SAMPLES: &str = "adaspace_recorded_samples_total";
/// Gauge: samples waiting in all buffers.
pub const BUFFER_FILL: &str = "adaspace_buffer_fill";
/// Counter: adaptations run, by trigger (`auto`, `manual`).
pub const ADAPTATIONS: &str = "adaspace_adaptations_total";
/// Histogram: wall time of one adaptation, take to swap.
pub const ADAPTATION_SECONDS: &str = "adaspace_adaptation_seconds";
/// Counter: new action sets swapped in.
pub const SWAPS: &str = "adaspace_swaps_total";
/// Counter: why adaptations ran or scheduled checks skipped one, by `decision`
/// (`interval`, `manual`, `error_rose`, `reach_collapsed`, `max_interval`, `stable`,
/// `no_baseline`, `converging`).
pub const SCHEDULE_DECISIONS: &str = "adaspace_schedule_decisions_total";
/// Counter: new action sets refused as worse than the current one.
pub const REFUSED_SWAPS: &str = "adaspace_refused_swaps_total";
/// Counter: snapshot writes that failed (the swap was then not made).
pub const PERSIST_FAILURES: &str = "adaspace_persist_failures_total";
/// Gauge: live sessions.
pub const SESSIONS: &str = "adaspace_sessions";
/// Counter: sessions deleted by the server for being idle past their TTL.
pub const EXPIRED_SESSIONS: &str = "adaspace_expired_sessions_total";
/// Gauge: Unix time of the last swap of any session, seconds (0 = none since the
/// sessions were created; restored sessions' last swaps count).
pub const LAST_SWAP: &str = "adaspace_last_swap_timestamp_seconds";
/// Gauge: 1 while the server drains (SIGTERM/SIGINT received), else 0.
pub const DRAINING: &str = "adaspace_draining";
/// Gauge: always 1, labelled `version` and `git_sha` (`unknown` unless the build set
/// `ADASPACE_GIT_SHA`).
pub const BUILD_INFO: &str = "adaspace_build_info";
/// Counter: gRPC calls ended, by `service`, `method`, `type` and `code`.
pub const GRPC_REQUESTS: &str = "adaspace_grpc_requests_total";
/// Histogram: seconds from a call's arrival to its status, same labels (a stream's
/// lifetime, for the streaming methods).
pub const GRPC_SECONDS: &str = "adaspace_grpc_request_seconds";
/// Gauge: streaming calls open, by `service` and `method`.
pub const GRPC_OPEN_STREAMS: &str = "adaspace_grpc_open_streams";

// Per session (label `session`), rendered from the registry at scrape time.
pub const SESSION_SAMPLE_MEAN_ERROR: &str = "adaspace_session_sample_mean_error";
pub const SESSION_VERSION: &str = "adaspace_session_version";
pub const SESSION_POINTS: &str = "adaspace_session_points";
pub const SESSION_BUFFER_FILL: &str = "adaspace_session_buffer_fill";
pub const SESSION_BUFFER_CAPACITY: &str = "adaspace_session_buffer_capacity";
pub const SESSION_RESOLUTION_P50: &str = "adaspace_session_resolution_p50";
pub const SESSION_REACH_P50: &str = "adaspace_session_reach_p50";
pub const SESSION_LAST_SWAP: &str = "adaspace_session_last_swap_timestamp_seconds";
pub const SESSION_QUERIES: &str = "adaspace_session_queries_total";
pub const SESSION_SWAPS: &str = "adaspace_session_swaps_total";
/// Gauge: live sessions left without per-session series (`telemetry::sessions::MAX_SESSION_SERIES`).
pub const SESSION_SERIES_OMITTED: &str = "adaspace_session_series_omitted";
