//! The buffered samples through a move, on real servers over loopback: ExportSession
//! with `include_samples` copies the whole buffer and leaves it buffered on the source
//! (as the proto says), ImportSession keeps every sample up to its own buffer's capacity
//! (spread over the buffer's shards, not piled into one), and `adaspace_buffer_fill`
//! agrees with the buffers on both sides afterwards, and after an adaptation empties one.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, SeedableRng};
use tonic::transport::Channel;

use crate::harness::*;

/// More rows than one buffer shard holds (100 000 / 8 = 12 500 by default), sent in
/// requests of the largest batch, each of which lands in one shard.
const BUFFERED: usize = 60_000;
const BATCH: usize = 4_000;

async fn fill(c: &mut ActionSpaceClient<Channel>, m: std::net::SocketAddr, id: &str) -> (u64, f64) {
    let fill = stats(c, id).await.buffer_fill;
    (fill, metric_value(&scrape(m).await, "adaspace_buffer_fill"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_export_copies_the_whole_buffer_and_the_import_keeps_what_fits() {
    let (d1, d2, d3) = (temp_dir(), temp_dir(), temp_dir());
    let one = Server::start(d1.path(), &["--node-id", "1"]);
    let two = Server::start(d2.path(), &["--node-id", "2"]);
    // A smaller buffer on this one: it keeps 16 000 of the 60 000.
    let three = Server::start(d3.path(), &["--node-id", "3", "--buffer-samples", "16000"]);
    let (mut c1, mut c2, mut c3) = (one.client().await, two.client().await, three.client().await);
    let (m1, m2, m3) = (one.metrics_addr(), two.metrics_addr(), three.metrics_addr());
    let mut rng = StdRng::seed_from_u64(11);

    let id = c1.create_session(spec(vec![0.0, 0.0], vec![1.0, 1.0], 85, MANUAL, 0)).await;
    let id = id.unwrap().into_inner().id;
    let mut stream = Stream::open(&mut c1).await;
    for _ in 0..BUFFERED / BATCH {
        let r = stream.ask(query(&id, cluster(&mut rng, &[0.5, 0.5], 0.4, BATCH), 1)).await;
        assert!(r.error.is_none(), "{:?}", r.error);
    }
    stream.finish().await;
    assert_eq!(fill(&mut c1, m1, &id).await, (BUFFERED as u64, BUFFERED as f64));

    let req =
        pb::ExportSessionRequest { session_id: id.clone(), include_samples: true, seal_seconds: 0 };
    let ex = c1.export_session(req).await.unwrap().into_inner();
    let carried = adaspace_server::session::decode_export(&ex.data).unwrap().samples;
    assert_eq!(carried.len(), BUFFERED * 2, "every buffered sample travels");
    assert_eq!(
        fill(&mut c1, m1, &id).await,
        (BUFFERED as u64, BUFFERED as f64),
        "the samples stay buffered on the source"
    );

    c2.import_session(pb::ImportSessionRequest { data: ex.data.clone() }).await.unwrap();
    assert_eq!(fill(&mut c2, m2, &id).await, (BUFFERED as u64, BUFFERED as f64));
    c3.import_session(pb::ImportSessionRequest { data: ex.data }).await.unwrap();
    let st = stats(&mut c3, &id).await;
    assert_eq!(st.buffer_capacity, 16_000);
    assert_eq!(fill(&mut c3, m3, &id).await, (16_000, 16_000.0), "up to its capacity");

    // The imported samples are the ones an adaptation there runs on, and the gauge
    // follows the buffer it empties.
    let r = c2.adapt(pb::AdaptRequest { session_id: id.clone(), max_iterations: 1 }).await;
    let r = r.unwrap().into_inner();
    assert_eq!(r.samples, BUFFERED as u64);
    assert_eq!(fill(&mut c2, m2, &id).await, (0, 0.0));
    assert_eq!(fill(&mut c1, m1, &id).await, (BUFFERED as u64, BUFFERED as f64));
    // A deletion takes its buffer out of the sum.
    c3.delete_session(pb::DeleteSessionRequest { session_id: id.clone() }).await.unwrap();
    assert_eq!(metric_value(&scrape(m3).await, "adaspace_buffer_fill"), 0.0);
}
