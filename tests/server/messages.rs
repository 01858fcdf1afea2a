//! What the server and its routing client say when something is wrong: a node-less
//! server's wrong-node status, a cause printed once (not once in the message and again
//! as its source), and a redirect loop between two replicas stopped with a message that
//! names it.

use std::{net::TcpListener, process::Command};

use adaspace_proto::{routing::RoutingClient, v1 as pb};
use tonic::Code;

use crate::harness::*;

const ID: &str = "6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_node_less_server_says_it_has_no_node_id() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &["--node-id", "none"]);
    let mut c = server.client().await;
    let id = format!("7.{ID}");
    let err = c.get_session(pb::GetSessionRequest { session_id: id.clone() }).await.unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition);
    assert_eq!(
        err.message(),
        format!(
            "session {id} is owned by node 7, and this server has no node id (it is a \
             single-node server): send the call to node 7"
        )
    );
}

/// `adaspace serve` with `args`, run to its exit: (success, stderr).
fn serve_fails(args: &[&str]) -> (bool, String) {
    let dir = temp_dir();
    let out = Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .arg("serve")
        .arg("--data-dir")
        .arg(dir.path())
        .args(args)
        .output()
        .unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn a_port_in_use_is_reported_once() {
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    for (flag, other, listener) in
        [("--listen", "--metrics-listen", "gRPC"), ("--metrics-listen", "--listen", "metrics")]
    {
        let (ok, stderr) = serve_fails(&[flag, &addr, other, "127.0.0.1:0"]);
        assert!(!ok, "{stderr}");
        let error = stderr.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| {
            panic!("{flag}: no error line in {stderr}");
        });
        assert_eq!(error.matches("Address already in use").count(), 1, "{flag}: {error}");
        // The library names the listener; the command line adds the flag the user typed.
        let said = format!("error: {flag}: binding the {listener} listener {addr}: ");
        assert!(error.starts_with(&said), "{flag}: {error}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_redirect_loop_between_two_replicas_is_named() {
    // Replica s says the session moved to d (a forged redirects file); d says the id's
    // node, s, owns it. Each points at the other.
    let (dir_s, dir_d) = (temp_dir(), temp_dir());
    let id = format!("s.{ID}");
    let forged = format!("{{\"{id}\": \"d\"}}");
    std::fs::write(dir_s.path().join("moved-sessions.json"), forged).unwrap();
    let s = Server::start(dir_s.path(), &["--node-id", "s"]);
    let d = Server::start(dir_d.path(), &["--node-id", "d"]);
    let targets = [format!("http://{}", s.addr), format!("http://{}", d.addr)];
    let rc = RoutingClient::connect(&targets).await.unwrap();
    let err = rc
        .call(&id, |mut c| {
            let session_id = id.clone();
            async move { c.get_session(pb::GetSessionRequest { session_id }).await }
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition);
    let m = err.message();
    assert!(
        m.starts_with(&format!("session {id}: redirect loop between nodes s -> d -> s")),
        "{m}"
    );
    assert!(m.ends_with("send the call to node s)"), "{m}");
}
