//! Transport security: TLS serves clients that verify the server's certificate (and
//! plaintext gets nowhere); a bearer token guards the API and reflection but not health.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use tokio::sync::mpsc;
use tokio_stream::{wrappers::ReceiverStream, StreamExt};
use tonic::{transport::Channel, Code};

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_verified_clients() {
    use tonic::transport::{Certificate, ClientTlsConfig};
    let dir = temp_dir();
    let certs = temp_dir();
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let (cert_pem, key_pem) = (ck.cert.pem(), ck.signing_key.serialize_pem());
    let (cert, key) = (certs.path().join("cert.pem"), certs.path().join("key.pem"));
    std::fs::write(&cert, &cert_pem).unwrap();
    std::fs::write(&key, &key_pem).unwrap();
    let server = Server::start(
        dir.path(),
        &["--tls-cert", cert.to_str().unwrap(), "--tls-key", key.to_str().unwrap()],
    );
    let tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(&cert_pem))
        .domain_name("localhost");
    let channel = Channel::from_shared(format!("https://localhost:{}", server.addr.port()))
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut c = ActionSpaceClient::new(channel);
    let s = c.create_session(spec(vec![0.0], vec![1.0], 7, AUTO, 0)).await.unwrap().into_inner();
    let mut stream = Stream::open(&mut c).await;
    let resp = stream.ask(query(&s.id, vec![0.1], 1)).await;
    assert_eq!((resp.keys.len(), resp.actions[0]), (1, 0.125));

    // Plaintext to a TLS listener gets nowhere.
    let plain = ActionSpaceClient::connect(format!("http://{}", server.addr)).await;
    if let Ok(mut plain) = plain {
        assert!(plain.list_sessions(pb::ListSessionsRequest {}).await.is_err());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bearer_auth_guards_the_api_but_not_health() {
    use tonic_health::pb::{health_check_response::ServingStatus, health_client::HealthClient};
    use tonic_reflection::pb::v1::{
        server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        ServerReflectionRequest,
    };
    let dir = temp_dir();
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "  s3cret-token\n").unwrap();
    let data = dir.path().join("data");
    let server = Server::start(&data, &["--auth-token-file", token_file.to_str().unwrap()]);
    let channel = server.channel().await;

    let with = |token: &'static str| {
        move |mut req: tonic::Request<()>| {
            req.metadata_mut().insert("authorization", token.parse().unwrap());
            Ok(req)
        }
    };
    let mut anonymous = ActionSpaceClient::new(channel.clone());
    let err = anonymous.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated);
    let mut wrong = ActionSpaceClient::with_interceptor(channel.clone(), with("Bearer s3cret"));
    assert_eq!(
        wrong.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err().code(),
        Code::Unauthenticated
    );
    let mut good =
        ActionSpaceClient::with_interceptor(channel.clone(), with("Bearer s3cret-token"));
    let s = good.create_session(spec(vec![0.0], vec![1.0], 7, AUTO, 0)).await.unwrap().into_inner();
    assert_eq!(
        good.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner().sessions.len(),
        1
    );
    // A stream without the token is refused before any message.
    let (_tx, rx) = mpsc::channel::<pb::NearestActionsRequest>(1);
    let err = anonymous.nearest_actions(ReceiverStream::new(rx)).await.unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated);
    assert!(good.get_session(pb::GetSessionRequest { session_id: s.id }).await.is_ok());

    // Health is open, for both the server and the service.
    let mut health = HealthClient::new(channel.clone());
    for service in ["", "adaspace.v1.ActionSpace"] {
        let r = health
            .check(tonic_health::pb::HealthCheckRequest { service: service.into() })
            .await
            .unwrap();
        assert_eq!(r.into_inner().status, ServingStatus::Serving as i32, "{service:?}");
    }

    // Reflection is behind the token too, and lists the services.
    let list = || {
        tokio_stream::iter([ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        }])
    };
    let mut anon_reflection = ServerReflectionClient::new(channel.clone());
    assert_eq!(
        anon_reflection.server_reflection_info(list()).await.unwrap_err().code(),
        Code::Unauthenticated
    );
    let mut reflection =
        ServerReflectionClient::with_interceptor(channel, with("Bearer s3cret-token"));
    let mut replies = reflection.server_reflection_info(list()).await.unwrap().into_inner();
    let reply = replies.next().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(services)) = reply.message_response else {
        panic!("{reply:?}")
    };
    let names: Vec<_> = services.service.into_iter().map(|s| s.name).collect();
    assert!(names.contains(&"adaspace.v1.ActionSpace".to_owned()), "{names:?}");
    assert!(names.contains(&"grpc.health.v1.Health".to_owned()), "{names:?}");
}
