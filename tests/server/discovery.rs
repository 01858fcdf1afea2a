//! Finding a server without its proto: reflection answers in both versions tools speak
//! (v1, and v1alpha for grpcurl < 1.9, Postman, Evans, grpcio-reflection), and
//! `adaspace health` probes it the way a container's HEALTHCHECK does, over the API port
//! or the plaintext health-only one (`--health-listen`).

use std::process::Command;

use tokio_stream::StreamExt;

use crate::harness::*;

/// What each reflection version lists: the API, health, and itself.
fn services(reflection: &str) -> Vec<String> {
    let own = format!("grpc.reflection.{reflection}.ServerReflection");
    sorted(vec!["adaspace.v1.ActionSpace".into(), "grpc.health.v1.Health".into(), own])
}

fn sorted(mut names: Vec<String>) -> Vec<String> {
    names.sort();
    names
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services_in_v1_and_v1alpha() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let channel = server.channel().await;

    {
        use tonic_reflection::pb::v1::{
            server_reflection_client::ServerReflectionClient,
            server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
            ServerReflectionRequest,
        };
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut client = ServerReflectionClient::new(channel.clone());
        let mut answers =
            client.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
        let Some(MessageResponse::ListServicesResponse(list)) =
            answers.next().await.unwrap().unwrap().message_response
        else {
            panic!("v1: not a service list")
        };
        let names = sorted(list.service.into_iter().map(|s| s.name).collect());
        assert_eq!(names, services("v1"));
    }
    {
        use tonic_reflection::pb::v1alpha::{
            server_reflection_client::ServerReflectionClient,
            server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
            ServerReflectionRequest,
        };
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut client = ServerReflectionClient::new(channel);
        let mut answers =
            client.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
        let Some(MessageResponse::ListServicesResponse(list)) =
            answers.next().await.unwrap().unwrap().message_response
        else {
            panic!("v1alpha: not a service list")
        };
        let names = sorted(list.service.into_iter().map(|s| s.name).collect());
        assert_eq!(names, services("v1alpha"));
    }
}

fn health(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .arg("health")
        .args(args)
        .env_remove("ADASPACE_HEALTH_TARGET")
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

#[test]
fn the_health_probe_exits_0_only_on_serving() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let target = format!("http://{}", server.addr);

    let (ok, text) = health(&["--target", &target]);
    assert!(ok, "{text}");
    assert_eq!(text.trim(), "SERVING");
    let (ok, text) = health(&["--target", &target, "--service", "adaspace.v1.ActionSpace"]);
    assert!(ok, "{text}");

    let (ok, text) = health(&["--target", &target, "--service", "no.such.Service"]);
    assert!(!ok);
    assert!(text.contains("NotFound"), "{text}");

    drop(server);
    let (ok, text) = health(&["--target", &target, "--timeout-secs", "2"]);
    assert!(!ok);
    assert!(text.contains("cannot connect"), "{text}");
    assert_eq!(text.lines().count(), 1, "one line: {text}");
}

/// `--health-listen`: the plaintext port kubelet's grpc probe asks when the API port
/// serves TLS. It answers health and nothing else, and goes away with the server.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_health_only_listener_serves_health_alone_in_plaintext() {
    use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
    let dir = temp_dir();
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    let (cert, key) = (cert.to_str().unwrap(), key.to_str().unwrap());
    let server = Server::start(
        &dir.path().join("data"),
        &["--tls-cert", cert, "--tls-key", key, "--health-listen", "127.0.0.1:0"],
    );
    let line = server.wait_for_log("health (grpc.health.v1 only, plaintext) listening on ");
    let rest = line.split("listening on ").nth(1).unwrap();
    let addr = rest.split_whitespace().next().unwrap().to_owned();
    let target = format!("http://{addr}");
    for service in ["", "adaspace.v1.ActionSpace"] {
        let (ok, text) = health(&["--target", &target, "--service", service]);
        assert!(ok, "{service:?}: {text}");
    }
    // No API there (and no reflection): only health is routed.
    let mut c = ActionSpaceClient::connect(target.clone()).await.unwrap();
    let err = c.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::Unimplemented, "{err:?}");
    assert!(server.terminate().success());
    let (ok, _) = health(&["--target", &target, "--timeout-secs", "2"]);
    assert!(!ok);
}
