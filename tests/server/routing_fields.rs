//! Routing reads structured fields, never words: a session moved from node 1 to node 2 is
//! followed by the Rust routing client when every status message it sees is reworded
//! (the owner travels in the `adaspace-owner-node` trailer), and the in-band
//! NearestActions error names the owner in `RpcStatus.owner_node`.

use adaspace_proto::{
    routing::{owner_in_band, RoutingClient},
    v1 as pb, OWNER_NODE_TRAILER,
};
use tonic::{Code, Status};

use crate::harness::*;

/// `s` with its message replaced by one that shares no words with the server's.
fn reworded(s: Status) -> Status {
    Status::with_metadata(s.code(), "reworded by the test", s.metadata().clone())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_moved_session_is_followed_whatever_its_message_says() {
    let TwoNodes { dirs: _dirs, one, two } = two_nodes();
    let (mut c1, mut c2) = (one.client().await, two.client().await);
    let (id, ex) = created_and_exported(&mut c1, 15, 30).await;
    let imported = c2.import_session(pb::ImportSessionRequest { data: ex.data }).await;
    let imported = imported.unwrap().into_inner();
    c1.complete_move(pb::CompleteMoveRequest {
        session_id: id.clone(),
        moved_to: "2".into(),
        version: ex.version,
        import_receipt: imported.import_receipt,
    })
    .await
    .unwrap();

    let moved = c1.get_session(pb::GetSessionRequest { session_id: id.clone() }).await;
    let moved = moved.unwrap_err();
    assert_eq!(moved.metadata().get(OWNER_NODE_TRAILER).unwrap(), "2");

    // The id names node 1, which no longer holds the session: only the trailer says where
    // it went.
    let targets = [format!("http://{}", one.addr), format!("http://{}", two.addr)];
    let rc = RoutingClient::connect(&targets).await.unwrap();
    assert_eq!(rc.node_for_session(&id), "1");
    let got = rc
        .call(&id, |mut c| {
            let session_id = id.clone();
            async move {
                let r = c.get_session(pb::GetSessionRequest { session_id }).await;
                r.map_err(reworded)
            }
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((got.id.as_str(), got.version), (id.as_str(), 1));
    assert_eq!(rc.node_for_session(&id), "2");

    // In band: the old owner answers the query with an error naming the new one.
    let mut stream = Stream::open(&mut c1).await;
    let answer = stream.ask(query(&id, vec![0.5], 1)).await;
    stream.finish().await;
    let mut error = answer.error.expect("the old owner refuses the query");
    assert_eq!(error.code, Code::FailedPrecondition as i32);
    assert_eq!(error.owner_node, "2");
    error.message = "reworded by the test".into();
    assert_eq!(owner_in_band(&error).as_deref(), Some("2"));
}
