//! Refined sessions as a client sees them: `refine_steps` is validated (INVALID_ARGUMENT
//! naming the field and the limit, nothing created or changed) and reported; an adapted
//! session serves points off the tree's lattice, and after a restart serves the same
//! points, keys and answers bit for bit.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

async fn create(
    c: &mut ActionSpaceClient<Channel>,
    refine_steps: Option<u32>,
) -> Result<pb::Session, tonic::Status> {
    let req = pb::CreateSessionRequest {
        low: vec![-1.0, 0.0],
        high: vec![1.0, 2.0],
        size: 85,
        policy: Some(pb::AdaptationPolicy { mode: MANUAL, refine_steps, ..Default::default() }),
        ..Default::default()
    };
    c.create_session(req).await.map(|r| r.into_inner())
}

fn policy(s: &pb::Session) -> pb::AdaptationPolicy {
    s.spec.as_ref().unwrap().policy.unwrap()
}

/// Whether every point of `set` is its cell's centre: under the 2^n split a level-L
/// node's unit-cube coordinate is an odd multiple of 2^-(L+1).
fn on_lattice(set: &pb::ActionSet, low: &[f64], high: &[f64]) -> bool {
    set.points.chunks_exact(set.dims as usize).zip(&set.levels).all(|(p, &level)| {
        p.iter().zip(low.iter().zip(high)).all(|(x, (l, h))| {
            let scaled = (x - l) / (h - l) * f64::from(2u32.pow(level + 1));
            (scaled - scaled.round()).abs() < 1e-9 && scaled.round() as i64 % 2 == 1
        })
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refine_steps_out_of_range_are_refused_naming_the_limit_and_change_nothing() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let want = "policy.refine_steps must be in 0..=64, got 65";
    let err = create(&mut c, Some(65)).await.unwrap_err();
    assert_eq!((err.code(), err.message()), (Code::InvalidArgument, want));
    let err = create(&mut c, Some(u32::MAX)).await.unwrap_err();
    assert_eq!(err.message(), "policy.refine_steps must be in 0..=64, got 4294967295");
    assert!(list(&mut c).await.is_empty());
    assert_eq!(session_files(dir.path()), 0);
    // Unset is the default, 1; 0 and 64 are taken.
    let s = create(&mut c, None).await.unwrap();
    assert_eq!(policy(&s).refine_steps, Some(1));
    assert_eq!(policy(&create(&mut c, Some(0)).await.unwrap()).refine_steps, Some(0));
    assert_eq!(policy(&create(&mut c, Some(64)).await.unwrap()).refine_steps, Some(64));
    let bad = pb::AdaptationPolicy { mode: MANUAL, refine_steps: Some(65), ..Default::default() };
    let req = pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(bad) };
    let err = c.update_session(req).await.unwrap_err();
    assert_eq!((err.code(), err.message()), (Code::InvalidArgument, want));
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id.clone() }).await.unwrap();
    assert_eq!(policy(&got.into_inner()).refine_steps, Some(1));
    // Changeable: a policy update sets it, and it survives a restart.
    let five = pb::AdaptationPolicy { mode: MANUAL, refine_steps: Some(5), ..Default::default() };
    let req = pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(five) };
    assert_eq!(policy(&c.update_session(req).await.unwrap().into_inner()).refine_steps, Some(5));
    drop(c);
    server.terminate();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id }).await.unwrap();
    assert_eq!(policy(&got.into_inner()).refine_steps, Some(5));
}

/// Sends 4 000 proto-actions around two centres (recorded), then adapts.
async fn fed_and_adapted(c: &mut ActionSpaceClient<Channel>, id: &str) -> pb::AdaptReport {
    let mut rng = StdRng::seed_from_u64(31);
    let mut stream = Stream::open(c).await;
    for centre in [[-0.4f32, 0.6], [0.3, 1.3]].iter().cycle().take(8) {
        let resp = stream.ask(query(id, cluster(&mut rng, centre, 0.2, 500), 4)).await;
        assert!(resp.error.is_none(), "{:?}", resp.error);
    }
    stream.finish().await;
    c.adapt(pb::AdaptRequest { session_id: id.into(), max_iterations: 0 })
        .await
        .unwrap()
        .into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refined_set_is_served_off_the_lattice_and_the_same_bit_for_bit_after_a_restart() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let (low, high) = ([-1.0, 0.0], [1.0, 2.0]);
    let refined = create(&mut c, None).await.unwrap();
    let lattice = create(&mut c, Some(0)).await.unwrap();
    let report = fed_and_adapted(&mut c, &refined.id).await;
    assert!(report.swapped, "{report:?}");
    let plain = fed_and_adapted(&mut c, &lattice.id).await;
    assert!(plain.swapped, "{plain:?}");
    let set = action_set(&mut c, &refined.id).await;
    assert!(!on_lattice(&set, &low, &high), "the refined set sits on the lattice");
    assert!(on_lattice(&action_set(&mut c, &lattice.id).await, &low, &high));
    // Answers come from the refined points.
    let probe: Vec<f32> = vec![-0.41, 0.63, 0.29, 1.31, 0.0, 1.0];
    let mut stream = Stream::open(&mut c).await;
    let mut q = query(&refined.id, probe.clone(), 3);
    q.record = Some(false);
    let before = stream.ask(q.clone()).await;
    stream.finish().await;
    assert_eq!(before.version, set.version);
    drop(c);
    server.terminate();

    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let again = action_set(&mut c, &refined.id).await;
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(again.version, set.version);
    assert_eq!(bits(&again.points), bits(&set.points));
    assert_eq!((&again.keys, &again.levels), (&set.keys, &set.levels));
    let mut stream = Stream::open(&mut c).await;
    let after = stream.ask(q).await;
    stream.finish().await;
    assert_eq!(after.version, before.version);
    assert_eq!(after.keys, before.keys);
    let fbits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(fbits(&after.actions), fbits(&before.actions));
    assert_eq!(fbits(&after.distances), fbits(&before.distances));
    // The lattice session came back on its lattice.
    assert!(on_lattice(&action_set(&mut c, &lattice.id).await, &low, &high));
}
