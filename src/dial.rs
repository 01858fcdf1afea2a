//! How the commands that talk to a running server (`health`, `drain`, `loadtest`) reach
//! it: one target syntax and one set of TLS and token options, with the `ADASPACE_*`
//! variables `serve` reads, so a command run beside a deployment (or inside its pod)
//! reaches it with the deployment's own settings.
//!
//! Targets, as the Python client takes them:
//! - `HOST:PORT`: what `serve` prints (`adaspace listening on 127.0.0.1:50051`);
//!   plaintext, or TLS when `--tls-ca` is given;
//! - `http://HOST:PORT`: plaintext; `https://HOST:PORT`: TLS (it needs `--tls-ca`: this
//!   build trusts no system roots);
//! - `unix:PATH` (or `unix:///abs/path`): a Unix socket, plaintext as `serve` serves it.
//!
//! TLS verifies the server's certificate against `--tls-ca` (for a self-signed server,
//! its own `--tls-cert` file) and the name in the target, or `--tls-server-name`. The
//! token (`--auth-token-file`, trimmed as `serve` trims it) goes on every call as
//! `authorization: Bearer TOKEN`; health checks are open on the server, so a token there
//! is harmless.

use std::{path::PathBuf, time::Duration};

use clap::Args;
use tonic::{
    metadata::{Ascii, MetadataValue},
    service::{interceptor::InterceptedService, Interceptor},
    transport::{Certificate, ClientTlsConfig, Endpoint, Uri},
    Request, Status,
};

/// The TLS and token options of every command that dials a server (flattened into each).
#[derive(Debug, Clone, Default, Args)]
pub struct DialArgs {
    /// PEM root certificate(s) the server's certificate must chain to (for a self-signed
    /// server, its --tls-cert file). Makes HOST:PORT targets TLS; https:// needs it.
    #[arg(long, env = "ADASPACE_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// The name the server's certificate must hold, when it is not the target's host
    /// (e.g. dialing 127.0.0.1 for a certificate made out to adaspace-0.adaspace).
    #[arg(long, env = "ADASPACE_TLS_SERVER_NAME")]
    pub tls_server_name: Option<String>,
    /// File holding the bearer token of a server started with --auth-token-file, sent
    /// on every call.
    #[arg(long, env = "ADASPACE_AUTH_TOKEN_FILE")]
    pub auth_token_file: Option<PathBuf>,
}

/// Why a server could not be dialed. Each names the target or the flag.
#[derive(Debug, thiserror::Error)]
pub enum DialError {
    #[error("{target:?}: not a server address: {why} (HOST:PORT, http://HOST:PORT, https://HOST:PORT or unix:PATH)")]
    Target { target: String, why: String },
    #[error("{target}: {scheme} is plaintext, but --tls-ca asks for TLS: use https://HOST:PORT or HOST:PORT, or drop --tls-ca")]
    PlaintextWithCa { target: String, scheme: &'static str },
    #[error("{target}: https:// needs --tls-ca FILE (the root certificate to verify the server with; this build trusts no system roots)")]
    NoCa { target: String },
    #[error("cannot read --{flag} file {}: {cause}", path.display())]
    Read { flag: &'static str, path: PathBuf, cause: std::io::Error },
    #[error("--auth-token-file {}: {why}", path.display())]
    BadToken { path: PathBuf, why: &'static str },
    #[error("--tls-ca / --tls-server-name: {}", adaspace_server::error_chain(cause))]
    Tls { cause: tonic::transport::Error },
    #[error("{target}: cannot connect: {}", adaspace_server::error_chain(cause))]
    Connect { target: String, cause: tonic::transport::Error },
}

/// Adds `authorization: Bearer TOKEN` to every call, when there is a token.
#[derive(Clone, Default)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl std::fmt::Debug for BearerToken {
    // The token must never reach a log line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() { "BearerToken(..)" } else { "BearerToken(none)" })
    }
}

impl Interceptor for BearerToken {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

/// A channel that carries the token: what every client of a dialed server is built on
/// (`ActionSpaceClient<dial::Channel>`). Named after tonic's, which it wraps, so code
/// written against a plain channel reads the same.
pub type Channel = InterceptedService<tonic::transport::Channel, BearerToken>;

/// A target with its options checked: the endpoint (timeouts to be set by the caller)
/// and the token. Connect it as often as needed (the load test opens several channels).
#[derive(Debug, Clone)]
pub struct Dialer {
    pub target: String,
    pub endpoint: Endpoint,
    pub token: BearerToken,
}

impl Dialer {
    /// Checks `target` against `args`, reading the CA and token files.
    pub fn new(target: &str, args: &DialArgs) -> Result<Self, DialError> {
        let bad = |why: &str| DialError::Target { target: target.into(), why: why.into() };
        let (uri, tls) = if let Some(path) = target.strip_prefix("unix:") {
            if path.trim_start_matches('/').is_empty() {
                return Err(bad("`unix:` needs a socket path"));
            }
            if args.tls_ca.is_some() {
                return Err(DialError::PlaintextWithCa { target: target.into(), scheme: "unix:" });
            }
            (target.to_owned(), false)
        } else if let Some(rest) = target.strip_prefix("https://") {
            if args.tls_ca.is_none() {
                return Err(DialError::NoCa { target: target.into() });
            }
            (format!("https://{}", host_port(rest).map_err(bad)?), true)
        } else if let Some(rest) = target.strip_prefix("http://") {
            if args.tls_ca.is_some() {
                return Err(DialError::PlaintextWithCa {
                    target: target.into(),
                    scheme: "http://",
                });
            }
            (format!("http://{}", host_port(rest).map_err(bad)?), false)
        } else if target.contains("://") {
            return Err(bad("unknown scheme"));
        } else {
            let tls = args.tls_ca.is_some();
            let scheme = if tls { "https" } else { "http" };
            (format!("{scheme}://{}", host_port(target).map_err(bad)?), tls)
        };
        let mut endpoint = Endpoint::from_shared(uri).map_err(|e| bad(&e.to_string()))?;
        if tls {
            let ca_path = args.tls_ca.as_ref().expect("TLS only with --tls-ca");
            let ca = read("tls-ca", ca_path)?;
            let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca));
            if let Some(name) = &args.tls_server_name {
                config = config.domain_name(name.clone());
            }
            endpoint = endpoint.tls_config(config).map_err(|cause| DialError::Tls { cause })?;
        }
        Ok(Self { target: target.to_owned(), endpoint, token: token(args)? })
    }

    /// One connection, within `timeout` when given.
    pub async fn connect(&self, timeout: Option<Duration>) -> Result<Channel, DialError> {
        let mut endpoint = self.endpoint.clone();
        if let Some(t) = timeout {
            endpoint = endpoint.connect_timeout(t);
        }
        let channel = endpoint
            .connect()
            .await
            .map_err(|cause| DialError::Connect { target: self.target.clone(), cause })?;
        Ok(InterceptedService::new(channel, self.token.clone()))
    }
}

/// `rest` as `HOST:PORT` (an optional trailing `/` dropped): a host and a port, nothing
/// else (no path, no credentials).
fn host_port(rest: &str) -> Result<&str, &'static str> {
    let hp = rest.strip_suffix('/').unwrap_or(rest);
    if hp.is_empty() {
        return Err("no host");
    }
    if hp.contains(['/', '@', '?', '#']) || hp.chars().any(char::is_whitespace) {
        return Err("only HOST:PORT may follow the scheme");
    }
    let uri: Uri = format!("http://{hp}").parse().map_err(|_| "not HOST:PORT")?;
    match uri.authority() {
        Some(a) if a.port_u16().is_some() && !a.host().is_empty() => Ok(hp),
        _ => Err("needs a port (HOST:PORT)"),
    }
}

fn read(flag: &'static str, path: &PathBuf) -> Result<Vec<u8>, DialError> {
    std::fs::read(path).map_err(|cause| DialError::Read { flag, path: path.clone(), cause })
}

fn token(args: &DialArgs) -> Result<BearerToken, DialError> {
    let Some(path) = &args.auth_token_file else { return Ok(BearerToken(None)) };
    let raw = read("auth-token-file", path)?;
    let token = String::from_utf8_lossy(&raw).trim().to_owned();
    if token.is_empty() {
        return Err(DialError::BadToken { path: path.clone(), why: "holds no token" });
    }
    let value = format!("Bearer {token}").parse().map_err(|_| DialError::BadToken {
        path: path.clone(),
        why: "the token is not printable ASCII",
    })?;
    Ok(BearerToken(Some(value)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uri(target: &str, args: &DialArgs) -> Result<String, String> {
        Dialer::new(target, args).map(|d| d.endpoint.uri().to_string()).map_err(|e| e.to_string())
    }

    #[test]
    fn every_target_form_serve_prints_or_clients_take_is_accepted() {
        let plain = DialArgs::default();
        assert_eq!(uri("127.0.0.1:43081", &plain).unwrap(), "http://127.0.0.1:43081/");
        assert_eq!(uri("http://127.0.0.1:43081", &plain).unwrap(), "http://127.0.0.1:43081/");
        assert_eq!(uri("http://localhost:1/", &plain).unwrap(), "http://localhost:1/");
        assert_eq!(uri("[::1]:50051", &plain).unwrap(), "http://[::1]:50051/");
        assert!(uri("unix:/run/a.sock", &plain).is_ok());
        assert!(uri("unix:///run/a.sock", &plain).is_ok());
    }

    #[test]
    fn bad_targets_and_option_clashes_say_what_is_wrong() {
        let plain = DialArgs::default();
        for (target, why) in [
            ("127.0.0.1", "needs a port"),
            ("http://", "no host"),
            ("http://h:1/path", "only HOST:PORT"),
            ("ftp://h:1", "unknown scheme"),
            ("unix:", "needs a socket path"),
            ("h:port", "needs a port"),
        ] {
            let e = uri(target, &plain).unwrap_err();
            assert!(e.contains(why) && e.contains("HOST:PORT, http://"), "{target}: {e}");
        }
        let e = uri("https://h:1", &plain).unwrap_err();
        assert!(e.contains("https:// needs --tls-ca"), "{e}");
        let ca = DialArgs { tls_ca: Some("/nonexistent/ca.pem".into()), ..Default::default() };
        let e = uri("http://h:1", &ca).unwrap_err();
        assert!(e.contains("http:// is plaintext"), "{e}");
        let e = uri("unix:/a.sock", &ca).unwrap_err();
        assert!(e.contains("unix: is plaintext"), "{e}");
        let e = uri("h:1", &ca).unwrap_err();
        assert!(e.starts_with("cannot read --tls-ca file /nonexistent/ca.pem: "), "{e}");
    }

    #[test]
    fn the_token_file_is_trimmed_and_must_hold_a_token() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("token");
        let args = DialArgs { auth_token_file: Some(path.clone()), ..Default::default() };
        std::fs::write(&path, " \n").unwrap();
        assert!(uri("h:1", &args).unwrap_err().ends_with("holds no token"));
        std::fs::write(&path, "  s3cret\n").unwrap();
        let mut token = Dialer::new("h:1", &args).unwrap().token;
        let req = token.call(Request::new(())).unwrap();
        assert_eq!(req.metadata().get("authorization").unwrap(), "Bearer s3cret");
        assert_eq!(format!("{token:?}"), "BearerToken(..)");
    }
}
