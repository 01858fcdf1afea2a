//! The Unix-domain-socket listener (`--listen unix:PATH`): the same API, health and
//! reflection as TCP, behind the same bearer token, in plaintext even when TCP has TLS;
//! a stale socket file is replaced, anything else at the path is refused and left alone;
//! the file is made 0660 and removed on a clean shutdown.

use std::{
    os::unix::fs::{FileTypeExt, PermissionsExt},
    path::Path,
    process::{Command, Stdio},
};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use tokio_stream::StreamExt;
use tonic::{
    transport::{Channel, Endpoint},
    Code,
};

use crate::harness::*;

/// A channel over the socket at `path`, as any client spells it (`unix:PATH`).
async fn unix_channel(path: &Path) -> Channel {
    let target = format!("unix:{}", path.display());
    Endpoint::from_shared(target).unwrap().connect().await.unwrap()
}

fn is_socket(path: &Path) -> bool {
    std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_socket())
}

/// `adaspace serve --listen unix:PATH` alone (no TCP listener), run to its exit: for
/// the starts that must fail.
fn serve_unix_only(data: &Path, sock: &Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .args(["serve", "--metrics-listen", "off", "--listen"])
        .arg(format!("unix:{}", sock.display()))
        .arg("--data-dir")
        .arg(data)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_socket_serves_the_api_health_and_reflection_behind_the_token() {
    use tonic_health::pb::{
        health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest,
    };
    use tonic_reflection::pb::v1::{
        server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        ServerReflectionRequest,
    };
    let dir = temp_dir();
    let sock = dir.path().join("adaspace.sock");
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "s3cret\n").unwrap();
    let listen = format!("unix:{}", sock.display());
    let token = token_file.to_str().unwrap();
    // TCP (the harness's --listen) and the socket, side by side.
    let server =
        Server::start(&dir.path().join("data"), &["--listen", &listen, "--auth-token-file", token]);
    assert!(is_socket(&sock));
    let mode = std::fs::metadata(&sock).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o660, "socket mode {mode:o}");

    let channel = unix_channel(&sock).await;
    let mut anonymous = ActionSpaceClient::new(channel.clone());
    let err = anonymous.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated, "the socket is no way around the token");
    let bearer = |mut req: tonic::Request<()>| {
        req.metadata_mut().insert("authorization", "Bearer s3cret".parse().unwrap());
        Ok(req)
    };
    let mut c = ActionSpaceClient::with_interceptor(channel.clone(), bearer);

    // A session made over the socket answers exactly, and is the one TCP sees.
    let s = c.create_session(spec(vec![-1.0], vec![1.0], 255, OFF, 0)).await.unwrap().into_inner();
    let set = c
        .get_action_set(pb::GetActionSetRequest { session_id: s.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut answers = c
        .nearest_actions(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    for q in [-0.9f32, 0.0, 0.37] {
        let req = query(&s.id, vec![q], 25);
        tx.send(req.clone()).await.unwrap();
        let resp = guard("answer", answers.next()).await.unwrap().unwrap();
        check_brute_force(&resp, &req, &set, &bounds(&[-1.0], &[1.0])).unwrap();
    }
    drop(tx);
    while let Some(item) = guard("stream end", answers.next()).await {
        item.unwrap();
    }
    let tcp = server.channel().await;
    let mut over_tcp = ActionSpaceClient::with_interceptor(tcp, bearer);
    let seen = over_tcp.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner();
    assert_eq!(seen.sessions.iter().map(|x| &x.id).collect::<Vec<_>>(), [&s.id]);

    // Health is open over the socket too, and so is what `adaspace health` asks.
    let r = HealthClient::new(channel.clone())
        .check(HealthCheckRequest { service: "adaspace.v1.ActionSpace".into() })
        .await
        .unwrap();
    assert_eq!(r.into_inner().status, ServingStatus::Serving as i32);
    let probe = Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .args(["health", "--target", &listen])
        .output()
        .unwrap();
    assert!(probe.status.success(), "{}", String::from_utf8_lossy(&probe.stderr));

    // Reflection, behind the token as on TCP.
    let list = tokio_stream::iter([ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    }]);
    let mut reflection = ServerReflectionClient::with_interceptor(channel, bearer);
    let mut replies = reflection.server_reflection_info(list).await.unwrap().into_inner();
    let reply = guard("reflection", replies.next()).await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(services)) = reply.message_response else {
        panic!("{reply:?}")
    };
    let names: Vec<_> = services.service.into_iter().map(|s| s.name).collect();
    assert!(names.contains(&"adaspace.v1.ActionSpace".to_owned()), "{names:?}");

    // A clean stop removes the socket file.
    assert!(server.terminate().success());
    assert!(!sock.exists(), "socket file left after SIGTERM");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_tls_on_tcp_the_socket_stays_plaintext() {
    let dir = temp_dir();
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    let sock = dir.path().join("a.sock");
    let listen = format!("unix:{}", sock.display());
    let (cert, key) = (cert.to_str().unwrap(), key.to_str().unwrap());
    let server = Server::start(
        &dir.path().join("data"),
        &["--listen", &listen, "--tls-cert", cert, "--tls-key", key],
    );
    let mut c = ActionSpaceClient::new(unix_channel(&sock).await);
    let s = c.create_session(spec(vec![0.0], vec![1.0], 7, OFF, 0)).await.unwrap().into_inner();
    let mut stream = Stream::open(&mut c).await;
    let resp = stream.ask(query(&s.id, vec![0.1], 1)).await;
    assert_eq!((resp.keys.len(), resp.actions[0]), (1, 0.125));
    stream.finish().await;
    // TCP still wants TLS.
    if let Ok(mut plain) = ActionSpaceClient::connect(format!("http://{}", server.addr)).await {
        assert!(plain.list_sessions(pb::ListSessionsRequest {}).await.is_err());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stale_socket_is_replaced_a_live_or_foreign_file_is_refused() {
    let dir = temp_dir();
    let sock = dir.path().join("adaspace.sock");
    // What a server killed with -9 leaves: a socket file nobody listens on.
    drop(std::os::unix::net::UnixListener::bind(&sock).unwrap());
    assert!(is_socket(&sock));
    let server =
        Server::start(&dir.path().join("data"), &["--listen", &format!("unix:{}", sock.display())]);
    server.wait_for_log("removing a stale socket file");
    let mut c = ActionSpaceClient::new(unix_channel(&sock).await);
    assert!(c
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .unwrap()
        .into_inner()
        .sessions
        .is_empty());

    // A second server on the live socket (its own data directory) refuses to start and
    // leaves the first one serving.
    let (ok, err) = serve_unix_only(&dir.path().join("data2"), &sock);
    assert!(!ok);
    assert!(err.contains("another process is listening on this socket"), "{err}");
    assert!(c.list_sessions(pb::ListSessionsRequest {}).await.is_ok());

    // The first one, killed -9, leaves its file; the next start replaces it and, alone
    // on the socket (no TCP listener), announces it as `unix:PATH`.
    server.kill_9();
    assert!(is_socket(&sock));
    let mut child = Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .args(["serve", "--metrics-listen", "off", "--listen"])
        .arg(format!("unix://{}", sock.display()))
        .arg("--data-dir")
        .arg(dir.path().join("data"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut first,
    )
    .unwrap();
    assert_eq!(first.trim_end(), format!("adaspace listening on unix:{}", sock.display()));
    let mut c = ActionSpaceClient::new(unix_channel(&sock).await);
    assert!(c.list_sessions(pb::ListSessionsRequest {}).await.is_ok());
    child.kill().unwrap();
    child.wait().unwrap();

    // Not a socket: refused, and the file is untouched.
    let plain = dir.path().join("not-a-socket");
    std::fs::write(&plain, "keep me").unwrap();
    let (ok, err) = serve_unix_only(&dir.path().join("data3"), &plain);
    assert!(!ok);
    assert!(err.contains("exists and is not a socket"), "{err}");
    assert_eq!(std::fs::read_to_string(&plain).unwrap(), "keep me");
}
