//! The commands that dial a server (`health`, `drain`, `loadtest`) reach it the way the
//! deployment serves it: the address `serve` prints (bare HOST:PORT), TLS verified
//! against a CA file (`--tls-ca` / `ADASPACE_TLS_CA`), and the bearer token
//! (`--auth-token-file` / `ADASPACE_AUTH_TOKEN_FILE`, the variable `serve` reads).

use std::{path::Path, process::Command};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use tonic::transport::{Certificate, Channel, ClientTlsConfig};

use crate::harness::*;

/// The built binary with `args` and `env`, none of the dial variables inherited: (exit
/// success, stdout + stderr).
fn run(args: &[&str], env: &[(&str, &Path)]) -> (bool, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_adaspace"));
    for var in [
        "ADASPACE_HEALTH_TARGET",
        "ADASPACE_TLS_CA",
        "ADASPACE_TLS_SERVER_NAME",
        "ADASPACE_AUTH_TOKEN_FILE",
    ] {
        cmd.env_remove(var);
    }
    let out = cmd.args(args).envs(env.iter().copied()).output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

/// A TLS + token replica as `deploy/kubernetes/statefulset.yaml` runs one.
struct Secured {
    server: Server,
    _data: tempfile::TempDir,
}

fn secured(node: &str, cert: &Path, key: &Path, token: &Path) -> Secured {
    let data = temp_dir();
    let (cert, key, token) =
        (cert.to_str().unwrap(), key.to_str().unwrap(), token.to_str().unwrap());
    let server = Server::start(
        data.path(),
        &["--node-id", node, "--tls-cert", cert, "--tls-key", key, "--auth-token-file", token],
    );
    Secured { server, _data: data }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_drain_reach_a_tls_and_token_deployment() {
    let files = temp_dir();
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let (cert_pem, key_pem) = (ck.cert.pem(), ck.signing_key.serialize_pem());
    let (cert, key, token) =
        (files.path().join("tls.crt"), files.path().join("tls.key"), files.path().join("token"));
    std::fs::write(&cert, &cert_pem).unwrap();
    std::fs::write(&key, &key_pem).unwrap();
    std::fs::write(&token, "s3cret-token\n").unwrap();
    let (a, b) = (secured("2", &cert, &key, &token), secured("0", &cert, &key, &token));
    let (port_a, port_b) = (a.server.addr.port(), b.server.addr.port());

    // Sessions on node 2 through a TLS + token client.
    let channel = Channel::from_shared(format!("https://localhost:{port_a}"))
        .unwrap()
        .tls_config(
            ClientTlsConfig::new()
                .ca_certificate(Certificate::from_pem(&cert_pem))
                .domain_name("localhost"),
        )
        .unwrap()
        .connect()
        .await
        .unwrap();
    let bearer = |mut req: tonic::Request<()>| {
        req.metadata_mut().insert("authorization", "Bearer s3cret-token".parse().unwrap());
        Ok(req)
    };
    let mut c = ActionSpaceClient::with_interceptor(channel, bearer);
    for _ in 0..3 {
        c.create_session(spec(vec![0.0], vec![1.0], 7, MANUAL, 0)).await.unwrap();
    }

    // Health: https:// with --tls-ca; the bare address with the CA and the name from the
    // environment (the certificate is made out to localhost, the address is an IP).
    let https_a = format!("https://localhost:{port_a}");
    let ca = cert.to_str().unwrap();
    let (ok, text) = run(&["health", "--target", &https_a, "--tls-ca", ca], &[]);
    assert!(ok && text.trim() == "SERVING", "{text}");
    let bare_a = a.server.addr.to_string();
    let mut health = Command::new(env!("CARGO_BIN_EXE_adaspace"));
    let out = health
        .args(["health", "--target", &bare_a])
        .env("ADASPACE_TLS_CA", &cert)
        .env("ADASPACE_TLS_SERVER_NAME", "localhost")
        .env_remove("ADASPACE_AUTH_TOKEN_FILE")
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && text.trim() == "SERVING", "{text}");
    // Without a CA the probe speaks plaintext, which the TLS port does not answer.
    let (ok, text) = run(&["health", "--target", &bare_a, "--timeout-secs", "5"], &[]);
    assert!(!ok, "{text}");

    // Drain without the token: refused by the server, nothing moved.
    let https_b = format!("https://localhost:{port_b}");
    let (ok, text) = run(&["drain", "--target", &https_a, "--to", &https_b, "--tls-ca", ca], &[]);
    assert!(!ok && text.contains("Unauthenticated"), "{text}");
    // With the token from the variable `serve` reads, and the CA from its own: all move.
    let env = [("ADASPACE_AUTH_TOKEN_FILE", token.as_path()), ("ADASPACE_TLS_CA", cert.as_path())];
    let (ok, text) = run(&["drain", "--target", &https_a, "--to", &https_b], &env);
    assert!(ok, "{text}");
    assert!(
        text.contains("drained node 2 into node 0: 3 sessions, 3 moved, 0 not moved"),
        "{text}"
    );
    let left = c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner().sessions;
    assert!(left.is_empty(), "{left:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_commands_take_the_address_serve_prints() {
    let (dir_a, dir_b) = (temp_dir(), temp_dir());
    let a = Server::start(dir_a.path(), &["--node-id", "a"]);
    let b = Server::start(dir_b.path(), &["--node-id", "b"]);
    let mut c = a.client().await;
    c.create_session(spec(vec![0.0], vec![1.0], 7, MANUAL, 0)).await.unwrap();

    // `adaspace listening on 127.0.0.1:PORT`: that address, as printed.
    let (bare_a, bare_b) = (a.addr.to_string(), b.addr.to_string());
    let (ok, text) = run(&["health", "--target", &bare_a], &[]);
    assert!(ok && text.trim() == "SERVING", "{text}");
    let (ok, text) = run(&["drain", "--target", &bare_a, "--to", &bare_b], &[]);
    assert!(ok, "{text}");
    assert!(
        text.contains("drained node a into node b: 1 sessions, 1 moved, 0 not moved"),
        "{text}"
    );
    let (ok, text) = run(
        &["loadtest", "--target", &bare_b, "--duration", "0.2", "--max-requests", "20", "--json"],
        &[],
    );
    assert!(ok, "{text}");

    // What is not an address is refused before dialing, naming the forms taken.
    for bad in ["127.0.0.1", "ftp://127.0.0.1:1", "http://h:1/path"] {
        let (ok, text) = run(&["health", "--target", bad], &[]);
        assert!(!ok, "{bad}: {text}");
        assert!(
            text.contains("(HOST:PORT, http://HOST:PORT, https://HOST:PORT or unix:PATH)"),
            "{text}"
        );
        assert_eq!(text.lines().count(), 1, "one line: {text}");
    }
}
