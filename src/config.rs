//! The command line of `adaspace serve`: its flags (each also an `ADASPACE_*`
//! environment variable), validated once into the [`ServerConfig`] the server trusts.
//! Only the CLI uses this module; the server itself never sees clap.

use std::{fmt, net::SocketAddr, path::PathBuf, str::FromStr, time::Duration};

use clap::{Args, ValueEnum};

use adaspace_core::Limits;

use adaspace_server::{
    limits::ServerLimits,
    server::{ListenAddr, ServerConfig, TlsFiles},
    session::{NodeId, MAX_NODE_ID_CHARS},
    telemetry::LogFormat,
};

/// How log lines on stderr are formatted (`telemetry::LogFormat`, as a flag).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormatFlag {
    Text,
    Json,
}

impl From<LogFormatFlag> for LogFormat {
    fn from(f: LogFormatFlag) -> Self {
        match f {
            LogFormatFlag::Text => LogFormat::Text,
            LogFormatFlag::Json => LogFormat::Json,
        }
    }
}

/// Where the Prometheus endpoint (or the health-only listener) listens: an address, or
/// `off`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MetricsListen(pub Option<SocketAddr>);

impl FromStr for MetricsListen {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.eq_ignore_ascii_case("off") {
            return Ok(Self(None));
        }
        s.parse().map(|a| Self(Some(a))).map_err(|e| format!("{s:?}: {e} (or `off`)"))
    }
}

impl fmt::Display for MetricsListen {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(a) => write!(f, "{a}"),
            None => f.write_str("off"),
        }
    }
}

/// `adaspace serve`: the gRPC action-space server.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// gRPC listener: HOST:PORT (TCP; port 0: an ephemeral port, printed on stdout) or
    /// unix:PATH (a Unix-domain socket, plaintext, mode 0660; a stale socket file is
    /// replaced). Repeat it (or separate with commas) for several; the default applies
    /// only when none is given.
    #[arg(long, env = "ADASPACE_LISTEN", default_value = "127.0.0.1:50051", value_delimiter = ',')]
    pub listen: Vec<ListenAddr>,
    /// Prometheus `/metrics` listen address, or `off` (port 0 allowed).
    #[arg(long, env = "ADASPACE_METRICS_LISTEN", default_value = "127.0.0.1:9464")]
    pub metrics_listen: MetricsListen,
    /// Connections the /metrics port serves at once; one more is answered 503 and closed.
    /// Lowered to 1/8 of the file descriptor limit when that is smaller, so the port
    /// cannot starve the gRPC listeners.
    #[arg(long, env = "ADASPACE_METRICS_MAX_CONNECTIONS", default_value_t = adaspace_server::telemetry::DEFAULT_METRICS_MAX_CONNECTIONS)]
    pub metrics_max_connections: usize,
    /// A plaintext TCP listener serving grpc.health.v1 only (no API, no reflection), for
    /// probes that can speak neither TLS nor a token, such as kubelet's `grpc` probe; or
    /// `off`.
    #[arg(long, env = "ADASPACE_HEALTH_LISTEN", default_value = "off")]
    pub health_listen: MetricsListen,
    /// Where session snapshots are kept.
    #[arg(long, env = "ADASPACE_DATA_DIR", default_value = "./adaspace-data")]
    pub data_dir: PathBuf,
    /// How log lines on stderr are formatted: text for people, json (one object per line)
    /// for a log collector.
    #[arg(long, env = "ADASPACE_LOG_FORMAT", value_enum, default_value_t = LogFormatFlag::Text)]
    pub log_format: LogFormatFlag,
    /// PEM certificate chain; enables TLS together with --tls-key.
    #[arg(long, env = "ADASPACE_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for --tls-cert.
    #[arg(long, env = "ADASPACE_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// File holding the bearer token every ActionSpace call must carry
    /// (`authorization: Bearer TOKEN`); health checks stay open.
    #[arg(long, env = "ADASPACE_AUTH_TOKEN_FILE")]
    pub auth_token_file: Option<PathBuf>,
    /// Seconds open streams get to finish after SIGTERM/SIGINT.
    #[arg(long, env = "ADASPACE_SHUTDOWN_GRACE_SECS", default_value_t = 10.0)]
    pub shutdown_grace_secs: f64,

    /// Live sessions at most.
    #[arg(long, env = "ADASPACE_MAX_SESSIONS", default_value_t = 256)]
    pub max_sessions: usize,
    /// Dimensions of an action box at most.
    #[arg(long, env = "ADASPACE_MAX_DIMS", default_value_t = Limits::default().max_dims)]
    pub max_dims: usize,
    /// Discrete actions (size k) per session at most.
    #[arg(long, env = "ADASPACE_MAX_SIZE", default_value_t = ServerLimits::DEFAULT_MAX_SIZE)]
    pub max_size: u64,
    /// Deepest tree level a session may ask for, and the default it gets.
    #[arg(long, env = "ADASPACE_MAX_DEPTH", default_value_t = Limits::DEFAULT_MAX_DEPTH)]
    pub max_depth: u32,
    /// Proto-actions per NearestActions request at most.
    #[arg(long, env = "ADASPACE_MAX_BATCH", default_value_t = 4096)]
    pub max_batch: usize,
    /// K per NearestActions request at most.
    #[arg(long, env = "ADASPACE_MAX_K", default_value_t = 1024)]
    pub max_k: u32,
    /// Largest gRPC message accepted or sent, in bytes.
    #[arg(long, env = "ADASPACE_MAX_MESSAGE_BYTES", default_value_t = 64 << 20)]
    pub max_message_bytes: usize,
    /// Proto-actions buffered per session for the next adaptation (a reservoir sample
    /// when more arrive).
    #[arg(long, env = "ADASPACE_BUFFER_SAMPLES", default_value_t = 100_000)]
    pub buffer_samples: usize,
    /// Preset samples accepted at CreateSession at most.
    #[arg(long, env = "ADASPACE_MAX_PRESET_SAMPLES", default_value_t = 1_000_000)]
    pub max_preset_samples: usize,
    /// The memory budget: the sum of live sessions' sizes at most (default: half the
    /// machine's memory at the measured peak bytes per point; docs/operations.md, "Memory").
    #[arg(long, env = "ADASPACE_MAX_TOTAL_POINTS")]
    pub max_total_points: Option<u64>,
    /// Seconds a session may stay idle before it is deleted, file and all, when its
    /// CreateSession set no `idle_ttl_seconds`; 0 = never. Idle: no NearestActions
    /// request and no call naming it, no work in progress (an Adapt, an export) and no
    /// seal in force; an open stream without requests is not use.
    #[arg(long, env = "ADASPACE_SESSION_IDLE_TTL", default_value_t = 0)]
    pub session_idle_ttl: u64,
    /// This replica's node id: 1..=32 characters of [a-z0-9-]; the session ids it
    /// issues are `<node>.<uuid>`. Default: the StatefulSet ordinal of the hostname
    /// (`adaspace-2` → `2`); none when the hostname has no ordinal (plain-UUID ids,
    /// single node). `--node-id none` forces none.
    #[arg(long, env = "ADASPACE_NODE_ID")]
    pub node_id: Option<String>,
}

/// The host's name, as a pod sees it: `HOSTNAME` (set by Kubernetes and shells), else
/// the kernel's.
fn hostname() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.trim().is_empty())
        .or_else(|| std::fs::read_to_string("/proc/sys/kernel/hostname").ok())
        .unwrap_or_default()
}

/// `--node-id`'s value, or the default from `hostname`.
fn node_id(flag: Option<&str>, hostname: &str) -> Result<Option<NodeId>, ConfigError> {
    match flag {
        Some("none") => Ok(None),
        Some(s) => NodeId::new(s).map(Some).map_err(|e| ConfigError::OutOfRange {
            flag: "node-id",
            range: format!("1..={MAX_NODE_ID_CHARS} characters of [a-z0-9-] (or `none`)"),
            got: e.got,
        }),
        None => Ok(NodeId::from_hostname(hostname)),
    }
}

/// Why a configuration was refused; each names the flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("--{flag} must be {range}, got {got}")]
    OutOfRange { flag: &'static str, range: String, got: String },
    #[error("cannot read --{flag} file {path}: {cause}")]
    Read { flag: &'static str, path: PathBuf, cause: std::io::Error },
    #[error("--auth-token-file {path} holds no token")]
    EmptyToken { path: PathBuf },
}

fn read(flag: &'static str, path: &PathBuf) -> Result<Vec<u8>, ConfigError> {
    std::fs::read(path).map_err(|source| ConfigError::Read {
        flag,
        path: path.clone(),
        cause: source,
    })
}

fn at_least<T: PartialOrd + fmt::Display>(
    flag: &'static str,
    got: T,
    min: T,
    max: Option<T>,
) -> Result<T, ConfigError> {
    let ok = got >= min && max.as_ref().is_none_or(|m| got <= *m);
    if ok {
        return Ok(got);
    }
    let range = match max {
        Some(m) => format!("in {min}..={m}"),
        None => format!(">= {min}"),
    };
    Err(ConfigError::OutOfRange { flag, range, got: got.to_string() })
}

impl ServeArgs {
    /// Validates the flags once and reads the files they name.
    pub fn to_config(&self) -> Result<ServerConfig, ConfigError> {
        let args = self;
        let space = Limits {
            max_dims: at_least("max-dims", args.max_dims, 1, Some(Limits::default().max_dims))?,
            max_size: at_least("max-size", args.max_size, 1, Some(u32::MAX as u64))?,
            max_depth: at_least("max-depth", args.max_depth, 1, Some(Limits::HARD_MAX_DEPTH))?,
        };
        let limits = ServerLimits {
            space,
            max_sessions: at_least("max-sessions", args.max_sessions, 1, None)?,
            max_batch: at_least("max-batch", args.max_batch, 1, None)?,
            max_k: at_least("max-k", args.max_k, 1, None)?,
            max_message_bytes: at_least("max-message-bytes", args.max_message_bytes, 1024, None)?,
            buffer_samples: at_least("buffer-samples", args.buffer_samples, 1, None)?,
            max_preset_samples: at_least("max-preset-samples", args.max_preset_samples, 0, None)?,
            max_total_points: match args.max_total_points {
                Some(n) => at_least("max-total-points", n, 1, None)?,
                None => ServerLimits::default_max_total_points(),
            },
            default_idle_ttl_secs: args.session_idle_ttl,
        };
        let grace = args.shutdown_grace_secs;
        if !(grace.is_finite() && (0.0..=3600.0).contains(&grace)) {
            return Err(ConfigError::OutOfRange {
                flag: "shutdown-grace-secs",
                range: "in 0..=3600".into(),
                got: grace.to_string(),
            });
        }
        let tls = match (&args.tls_cert, &args.tls_key) {
            (Some(c), Some(k)) => {
                Some(TlsFiles { cert_pem: read("tls-cert", c)?, key_pem: read("tls-key", k)? })
            }
            // clap's `requires` makes a lone cert or key a usage error before this point.
            _ => None,
        };
        let auth_token = match &args.auth_token_file {
            Some(path) => {
                let raw = read("auth-token-file", path)?;
                let token = String::from_utf8_lossy(&raw).trim().to_owned();
                if token.is_empty() {
                    return Err(ConfigError::EmptyToken { path: path.clone() });
                }
                Some(token)
            }
            None => None,
        };
        Ok(ServerConfig {
            listen: args.listen.clone(),
            metrics_listen: args.metrics_listen.0,
            metrics_max_connections: at_least(
                "metrics-max-connections",
                args.metrics_max_connections,
                1,
                None,
            )?,
            health_listen: args.health_listen.0,
            data_dir: args.data_dir.clone(),
            tls,
            auth_token,
            shutdown_grace: Duration::from_secs_f64(grace),
            limits,
            node_id: node_id(args.node_id.as_deref(), &hostname())?,
        })
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    fn parse(args: &[&str]) -> Result<ServerConfig, ConfigError> {
        let cli = Cli::try_parse_from(std::iter::once("t").chain(args.iter().copied())).unwrap();
        cli.serve.to_config()
    }

    #[test]
    fn defaults_are_the_documented_ones() {
        let c = parse(&[]).unwrap();
        assert_eq!(c.listen, vec![ListenAddr::Tcp("127.0.0.1:50051".parse().unwrap())]);
        assert_eq!(c.metrics_listen, Some("127.0.0.1:9464".parse().unwrap()));
        assert_eq!(c.data_dir, PathBuf::from("./adaspace-data"));
        assert_eq!(c.limits, ServerLimits::default());
        assert!(c.tls.is_none() && c.auth_token.is_none());
        assert_eq!(c.health_listen, None);
    }

    #[test]
    fn bad_values_name_the_flag() {
        let e = parse(&["--max-depth", "40"]).unwrap_err().to_string();
        assert_eq!(e, "--max-depth must be in 1..=31, got 40");
        let e = parse(&["--max-batch", "0"]).unwrap_err().to_string();
        assert_eq!(e, "--max-batch must be >= 1, got 0");
        let e = parse(&["--auth-token-file", "/nonexistent/token"]).unwrap_err().to_string();
        assert!(e.starts_with("cannot read --auth-token-file file /nonexistent/token"), "{e}");
        assert_eq!(parse(&["--metrics-listen", "off"]).unwrap().metrics_listen, None);
        let e = parse(&["--node-id", "Node.1"]).unwrap_err().to_string();
        assert_eq!(
            e,
            "--node-id must be 1..=32 characters of [a-z0-9-] (or `none`), got \"Node.1\""
        );
        assert_eq!(parse(&["--node-id", "eu-2"]).unwrap().node_id, NodeId::new("eu-2").ok());
    }

    #[test]
    fn the_node_id_defaults_to_the_statefulset_ordinal() {
        assert_eq!(node_id(None, "adaspace-2").unwrap(), NodeId::new("2").ok());
        assert_eq!(node_id(None, "vm").unwrap(), None);
        assert_eq!(node_id(Some("none"), "adaspace-2").unwrap(), None);
        assert_eq!(node_id(Some("7"), "adaspace-2").unwrap(), NodeId::new("7").ok());
    }

    #[test]
    fn listen_is_repeatable_and_takes_unix_sockets() {
        let c = parse(&["--listen", "0.0.0.0:50051", "--listen", "unix:/run/a.sock"]).unwrap();
        let tcp = ListenAddr::Tcp("0.0.0.0:50051".parse().unwrap());
        assert_eq!(c.listen, vec![tcp.clone(), ListenAddr::Unix("/run/a.sock".into())]);
        // Only a socket: no TCP listener at all.
        let c = parse(&["--listen", "unix:///run/b.sock"]).unwrap();
        assert_eq!(c.listen, vec![ListenAddr::Unix("/run/b.sock".into())]);
        assert_eq!(c.listen[0].to_string(), "unix:/run/b.sock");
        // The environment variable's form: comma-separated.
        let c = parse(&["--listen", "0.0.0.0:50051,unix:rel.sock"]).unwrap();
        assert_eq!(c.listen, vec![tcp, ListenAddr::Unix("rel.sock".into())]);
    }

    #[test]
    fn bad_listen_values_say_what_is_wrong() {
        let bad = |v: &str| {
            let cli = Cli::try_parse_from(["t", "--listen", v]).unwrap_err();
            cli.to_string()
        };
        assert!(bad("unix:").contains("needs a socket path"), "{}", bad("unix:"));
        let long = format!("unix:/{}", "a".repeat(120));
        assert!(bad(&long).contains("at most 107 bytes, this one is 121"), "{}", bad(&long));
        assert!(bad("localhost:1").contains("not HOST:PORT"), "{}", bad("localhost:1"));
    }
}
