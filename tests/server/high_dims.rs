//! Sessions past the 2^n split's 16 dims, through the real server with its default
//! flags: a 17-D session (Humanoid-v5's actions) created, queried, adapted, restarted
//! and queried again, every answer checked against brute force; a 64-D one at the
//! limit; a format-2 file (the last format without the split) restored; and what a
//! split cannot serve refused by name, with nothing created.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, Rng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

const MANUAL: i32 = pb::adaptation_policy::Mode::Manual as i32;
const FULL: i32 = pb::adaptation_policy::Split::Full as i32;
const WIDEST: i32 = pb::adaptation_policy::Split::Widest as i32;

fn create_req(dims: usize, size: u64, policy: pb::AdaptationPolicy) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        low: vec![-0.4; dims],
        high: vec![0.4; dims],
        size,
        policy: Some(policy),
        ..Default::default()
    }
}

fn manual() -> pb::AdaptationPolicy {
    pb::AdaptationPolicy { mode: MANUAL, ..Default::default() }
}

/// `rows` proto-actions of `dims` dims drawn uniformly from the box.
fn uniform(rng: &mut StdRng, dims: usize, rows: usize) -> Vec<f32> {
    (0..rows * dims).map(|_| rng.random_range(-0.4f32..0.4)).collect()
}

/// Asks `rows` (k = 8, not recorded) and checks the answer against brute force over the
/// session's current set.
async fn check_exact(c: &mut ActionSpaceClient<Channel>, id: &str, dims: usize, rows: Vec<f32>) {
    let set = action_set(c, id).await;
    let mut stream = Stream::open(c).await;
    let mut req = query(id, rows, 8);
    req.record = Some(false);
    let resp = stream.ask(req.clone()).await;
    assert!(resp.error.is_none(), "{:?}", resp.error);
    assert_eq!(resp.version, set.version);
    let b = bounds(&vec![-0.4; dims], &vec![0.4; dims]);
    check_brute_force(&resp, &req, &set, &b).unwrap();
    stream.finish().await;
}

fn split_of(s: &pb::Session) -> i32 {
    s.spec.as_ref().unwrap().policy.as_ref().unwrap().split
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_17_dim_session_is_served_exactly_across_an_adaptation_and_a_restart() {
    const DIMS: usize = 17;
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = c.create_session(create_req(DIMS, 2000, manual())).await.unwrap().into_inner();
    // The dims' default split, and its initial tree: full to the largest height within k.
    assert_eq!((s.dims, split_of(&s), s.points), (17, WIDEST, 1023));
    let mut rng = StdRng::seed_from_u64(17);
    let probes = uniform(&mut rng, DIMS, 40);
    check_exact(&mut c, &s.id, DIMS, probes.clone()).await;

    let mut stream = Stream::open(&mut c).await;
    let centre = [0.1f32; DIMS];
    for _ in 0..20 {
        let resp = stream.ask(query(&s.id, cluster(&mut rng, &centre, 0.08, 1000), 1)).await;
        assert!(resp.error.is_none(), "{:?}", resp.error);
    }
    stream.finish().await;
    let report = c
        .adapt(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 3 })
        .await
        .unwrap()
        .into_inner();
    assert!(report.swapped, "{report:?}");
    assert_eq!((report.version_after, report.size_after), (2, 2000));
    let near = cluster(&mut rng, &centre, 0.08, 40);
    check_exact(&mut c, &s.id, DIMS, near.clone()).await;
    check_exact(&mut c, &s.id, DIMS, probes.clone()).await;
    let before = action_set(&mut c, &s.id).await;
    drop(c);
    assert!(server.terminate().success());

    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id.clone() }).await.unwrap();
    let got = got.into_inner();
    assert_eq!((got.version, got.points, split_of(&got)), (2, 2000, WIDEST));
    assert_eq!(action_set(&mut c, &s.id).await, before);
    check_exact(&mut c, &s.id, DIMS, near).await;
    check_exact(&mut c, &s.id, DIMS, probes).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_64_dim_session_is_served_exactly_and_65_dims_are_refused() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = c.create_session(create_req(64, 500, manual())).await.unwrap().into_inner();
    assert_eq!((s.dims, split_of(&s), s.points), (64, WIDEST, 255));
    let mut rng = StdRng::seed_from_u64(64);
    check_exact(&mut c, &s.id, 64, uniform(&mut rng, 64, 20)).await;
    let err = c.create_session(create_req(65, 500, manual())).await.unwrap_err();
    assert_eq!(
        (err.code(), err.message()),
        (Code::InvalidArgument, "dims must be in 1..=64, got 65")
    );
    assert_eq!(list(&mut c).await.len(), 1);
    assert_eq!(session_files(dir.path()), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn what_a_split_cannot_serve_is_refused_by_name_and_nothing_is_created() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &["--max-dims", "40"]);
    let mut c = server.client().await;
    let thesis = pb::adaptation_policy::Expansion::Thesis as i32;
    let cases = [
        (create_req(41, 100, manual()), "dims must be in 1..=40, got 41"),
        (
            create_req(17, 100, pb::AdaptationPolicy { split: FULL, ..manual() }),
            "split = full supports dims up to 16, got dims = 17",
        ),
        (
            create_req(17, 254, pb::AdaptationPolicy { min_level: 7, ..manual() }),
            "min_level = 7 keeps the full tree of levels 0..=7, 255 points, which does not fit in size = 254",
        ),
        (
            create_req(2, 30, pb::AdaptationPolicy { split: WIDEST, min_level: 4, ..manual() }),
            "min_level = 4 keeps the full tree of levels 0..=4, 31 points, which does not fit in size = 30",
        ),
        (
            create_req(17, 100, pb::AdaptationPolicy { expansion: thesis, ..manual() }),
            "split = widest supports expansion = demand only, got expansion = thesis",
        ),
        (
            create_req(3, 100, pb::AdaptationPolicy { split: 7, ..manual() }),
            "policy.split: unknown enum value 7",
        ),
    ];
    for (req, want) in cases {
        let err = c.create_session(req).await.unwrap_err();
        assert_eq!((err.code(), err.message()), (Code::InvalidArgument, want));
    }
    assert!(list(&mut c).await.is_empty());
    assert_eq!(session_files(dir.path()), 0);

    // 40 dims (the flag's limit) with its floor exactly k: created.
    let ok = create_req(40, 255, pb::AdaptationPolicy { min_level: 7, ..manual() });
    let s = c.create_session(ok).await.unwrap().into_inner();
    assert_eq!((s.points, split_of(&s)), (255, WIDEST));
    // The split is the session's for its life: another is refused, the policy unchanged;
    // unspecified keeps it.
    let change = pb::AdaptationPolicy { split: FULL, min_level: 7, ..manual() };
    let err = c
        .update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(change) })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert_eq!(
        err.message(),
        "split = full cannot change: the session's tree was built with split = widest"
    );
    let keep = pb::AdaptationPolicy { adapt_every: 77, min_level: 7, ..manual() };
    let kept = c
        .update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(keep) })
        .await
        .unwrap()
        .into_inner();
    let p = kept.spec.unwrap().policy.unwrap();
    assert_eq!((p.split, p.adapt_every, p.min_level), (WIDEST, 77, 7));
    let raised = pb::AdaptationPolicy { min_level: 8, ..manual() };
    let err = c
        .update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(raised) })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err
        .message()
        .starts_with("min_level = 8 keeps the full tree of levels 0..=8, 511 points"));
}

/// The committed format-2 file (written by the last build without the split) is
/// restored by the server as the 2^n-split session it was, and keeps adapting.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_format_2_session_file_is_restored_with_the_split_its_tree_holds() {
    const ID: &str = "9323d77a-e2c7-4405-8b1b-b0955679b8f0";
    let dir = temp_dir();
    let fixture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/9323d77a-e2c7-4405-8b1b-b0955679b8f0.session"
    );
    std::fs::copy(fixture, dir.path().join(format!("{ID}.session"))).unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = c.get_session(pb::GetSessionRequest { session_id: ID.into() }).await.unwrap();
    let s = s.into_inner();
    let p = s.spec.as_ref().unwrap().policy.unwrap();
    assert_eq!((s.dims, s.version, s.points), (3, 2, 73));
    assert_eq!((p.split, p.min_level, p.mode, p.holdout_fraction), (FULL, 1, MANUAL, Some(0.25)));
    let mut rng = StdRng::seed_from_u64(2);
    let rows: Vec<f32> = (0..30)
        .flat_map(|_| {
            [
                rng.random_range(-1.0f32..1.0),
                rng.random_range(0.0f32..2.0),
                rng.random_range(-3.0f32..3.0),
            ]
        })
        .collect();
    let set = action_set(&mut c, ID).await;
    let mut stream = Stream::open(&mut c).await;
    let req = pb::NearestActionsRequest { record: Some(false), ..query(ID, rows, 5) };
    let resp = stream.ask(req.clone()).await;
    check_brute_force(&resp, &req, &set, &bounds(&[-1.0, 0.0, -3.0], &[1.0, 2.0, 3.0])).unwrap();
    stream.finish().await;
}
