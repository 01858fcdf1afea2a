//! Finding a server without its proto: reflection answers in both versions tools speak
//! (v1, and v1alpha for grpcurl < 1.9, Postman, Evans, grpcio-reflection), and
//! `adaspace health` probes it the way a container's HEALTHCHECK does.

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
