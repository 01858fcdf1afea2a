//! `adaspace drain --target ADDR --to ADDR`: moves every session of one replica to another,
//! for node maintenance. Per session, in this order, so a crash of any party at any
//! point loses nothing:
//!
//! 1. `ExportSession` on the source, sealed (`--seal-secs`, at most an hour): the source
//!    keeps answering queries from the exported version but no longer adapts it.
//! 2. `ImportSession` on the destination: persisted there before it answers OK with an
//!    import receipt. Until step 3 nobody is routed to the copy (the source still holds
//!    the session and serves it). A rerun's import of the same state answers OK again;
//!    a newer export replaces an older copy left by an interrupted move.
//! 3. `CompleteMove` on the source with the exported version and the receipt: refused
//!    unless the destination imported exactly that version and the source is still at
//!    it; then a redirect to the destination is written, and the session is deleted
//!    there. Idempotent: a second drain's CompleteMove finds the redirect and answers OK.
//!
//! When the source adapted past the export (its seal lapsed during a slow import),
//! CompleteMove answers ABORTED and deletes nothing: the drain exports again and retries
//! once (the newer export replaces the destination's copy), then reports a conflict.
//! Whatever the drain did not move it unseals on the source, where it stays live, and
//! says so only after asking the source. After the moves it checks every session the
//! destination holds under the source's node id: the source must redirect it to the
//! destination; one the source has no trace of (a move that lost its redirect) gets its
//! redirect back through the same protocol (moved back to the source and out again).
//! `--dry-run` lists what it would move and changes nothing; `--unseal` lifts the seal
//! of every session on `--target` and moves nothing.

use std::time::Duration;

use clap::Args;
use tonic::Code;

use crate::dial::{Channel, DialArgs, DialError, Dialer};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};

/// `adaspace drain`: move every session of a replica to another.
#[derive(Debug, Clone, Args)]
pub struct DrainArgs {
    /// The replica to empty: HOST:PORT, http://HOST:PORT, https://HOST:PORT or
    /// unix:PATH. --tls-ca and --auth-token-file apply to both replicas.
    #[arg(long)]
    pub target: String,
    /// The replica that takes its sessions (it must have a node id); same forms.
    #[arg(long, required_unless_present = "unseal")]
    pub to: Option<String>,
    /// How long each session stays sealed (not adapting) on the source while it moves;
    /// at most 3600.
    #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u32).range(1..=3600))]
    pub seal_secs: u32,
    /// Leave the buffered samples behind (they are moved by default).
    #[arg(long)]
    pub no_samples: bool,
    /// Print what would be moved, and move (and seal) nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Move nothing: lift the seal of every session on --target (what an interrupted
    /// drain left sealed), so they adapt again at once.
    #[arg(long, conflicts_with = "dry_run")]
    pub unseal: bool,
    #[command(flatten)]
    pub dial: DialArgs,
}

/// Why a drain could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum DrainError {
    #[error(transparent)]
    Dial(#[from] DialError),
    #[error("{url}: {call}: {code:?}: {message}")]
    Rpc { url: String, call: &'static str, code: Code, message: String },
    #[error("--to {url} has no node id (--node-id): sessions moved there could not be routed")]
    NoNodeId { url: String },
    #[error("--target and --to are the same node ({node})")]
    SameNode { node: String },
    #[error("{failed} of {total} sessions were not moved (see above; each line says where it is)")]
    Incomplete { failed: usize, total: usize },
}

/// What happened to one session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    Moved {
        version: u64,
    },
    /// The source already redirects it to the destination (another drain moved it).
    AlreadyMoved,
    /// Deleted on the source since the listing.
    Gone,
    /// Both hold it and neither copy may replace the other.
    Conflict {
        source: u64,
        destination: u64,
        /// Where it is now, as the source answered after the drain unsealed it.
        left: String,
    },
    Failed {
        why: String,
        left: String,
    },
}

async fn connect(url: &str, dial: &DialArgs) -> Result<ActionSpaceClient<Channel>, DrainError> {
    let channel = Dialer::new(url, dial)?.connect(Some(Duration::from_secs(10))).await?;
    // Exports of large sessions are large: as large as the servers accept.
    Ok(ActionSpaceClient::new(channel)
        .max_decoding_message_size(usize::MAX)
        .max_encoding_message_size(usize::MAX))
}

fn rpc<'a>(url: &'a str, call: &'static str) -> impl FnOnce(tonic::Status) -> DrainError + 'a {
    move |s| DrainError::Rpc { url: url.into(), call, code: s.code(), message: s.message().into() }
}

type Client = ActionSpaceClient<Channel>;

/// The source's owner trailer: where it says the session is.
fn owner_of(s: &tonic::Status) -> Option<String> {
    let owner = s.metadata().get(adaspace_proto::OWNER_NODE_TRAILER)?.to_str().ok()?;
    Some(owner.to_owned())
}

async fn get(c: &mut Client, id: &str) -> Result<pb::Session, tonic::Status> {
    c.get_session(pb::GetSessionRequest { session_id: id.into() }).await.map(|r| r.into_inner())
}

/// Drains `args.target` into `args.to`, printing one line per session and a summary.
pub async fn run(args: &DrainArgs) -> Result<(), DrainError> {
    let mut src = connect(&args.target, &args.dial).await?;
    if args.unseal {
        return unseal_all(&mut src, &args.target).await;
    }
    let to_url = args.to.clone().unwrap_or_default();
    let mut dst = connect(&to_url, &args.dial).await?;
    let info = |c: &mut Client| {
        let mut c = c.clone();
        async move { c.get_server_info(pb::GetServerInfoRequest {}).await }
    };
    let from_node = info(&mut src).await.map_err(rpc(&args.target, "GetServerInfo"))?;
    let to_node = info(&mut dst).await.map_err(rpc(&to_url, "GetServerInfo"))?;
    let (from_node, to_node) = (from_node.into_inner().node_id, to_node.into_inner().node_id);
    if to_node.is_empty() {
        return Err(DrainError::NoNodeId { url: to_url });
    }
    if from_node == to_node {
        return Err(DrainError::SameNode { node: to_node });
    }
    let sessions = src
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .map_err(rpc(&args.target, "ListSessions"))?
        .into_inner()
        .sessions;
    let from = if from_node.is_empty() { "(no node id)".to_owned() } else { from_node.clone() };
    if args.dry_run {
        for s in &sessions {
            println!("would move {} (version {}, {} points)", s.id, s.version, s.points);
        }
        println!(
            "dry run: would drain node {from} into node {to_node}: {} sessions; nothing was \
             changed",
            sessions.len()
        );
        return Ok(());
    }
    let total = sessions.len();
    let (mut moved, mut failed) = (0, 0);
    for s in sessions {
        let outcome = move_one(&mut src, &mut dst, &s.id, &to_node, args).await;
        match &outcome {
            Outcome::Moved { version } => {
                moved += 1;
                println!("moved {} (version {version})", s.id);
            }
            Outcome::AlreadyMoved => {
                moved += 1;
                println!("already moved {}: the source redirects it to node {to_node}", s.id);
            }
            Outcome::Gone => println!("gone {}: deleted on the source since the listing", s.id),
            Outcome::Conflict { source, destination, left } => {
                failed += 1;
                println!(
                    "conflict {}: version {source} on the source, {destination} on the \
                     destination, which holds another state that is not older (it adapted \
                     there): neither replaces the other; {left}",
                    s.id
                );
            }
            Outcome::Failed { why, left } => {
                failed += 1;
                println!("failed {}: {why}; {left}", s.id);
            }
        }
    }
    let (confirmed, restored, broken) = if from_node.is_empty() {
        (0, 0, 0)
    } else {
        check_redirects(&mut src, &mut dst, &from_node, &to_node, args).await
    };
    println!(
        "drained node {from} into node {to_node}: {total} sessions, {moved} moved, {failed} not \
         moved; {confirmed} redirects confirmed, {restored} restored, {broken} wrong"
    );
    if failed + broken > 0 {
        return Err(DrainError::Incomplete { failed: failed + broken, total: total + broken });
    }
    Ok(())
}

/// `--unseal`: every session on the source adapts again.
async fn unseal_all(src: &mut Client, url: &str) -> Result<(), DrainError> {
    let sessions = src
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .map_err(rpc(url, "ListSessions"))?
        .into_inner()
        .sessions;
    let mut unsealed = 0;
    for s in &sessions {
        match src.unseal_session(pb::UnsealSessionRequest { session_id: s.id.clone() }).await {
            Ok(_) => unsealed += 1,
            Err(e) => println!("failed {}: unseal: {:?}: {}", s.id, e.code(), e.message()),
        }
    }
    println!("unsealed {unsealed} of {} sessions", sessions.len());
    if unsealed < sessions.len() {
        return Err(DrainError::Incomplete {
            failed: sessions.len() - unsealed,
            total: sessions.len(),
        });
    }
    Ok(())
}

/// Ends a session's move that did not complete: unseals it on the source, then asks the
/// source where it is, so the line printed is what the source says, not a guess. A
/// redirect to the destination (another drain got there first) is a move.
async fn settle(src: &mut Client, id: &str, to_node: &str, outcome: Outcome) -> Outcome {
    let _ = src.unseal_session(pb::UnsealSessionRequest { session_id: id.into() }).await;
    let left = match get(src, id).await {
        Ok(s) => format!("left live on the source at version {}, unsealed", s.version),
        Err(s)
            if s.code() == Code::FailedPrecondition && owner_of(&s).as_deref() == Some(to_node) =>
        {
            return Outcome::AlreadyMoved;
        }
        Err(s) if s.code() == Code::NotFound => return Outcome::Gone,
        Err(s) => format!("its state on the source is unknown ({:?}: {})", s.code(), s.message()),
    };
    match outcome {
        Outcome::Conflict { source, destination, .. } => {
            Outcome::Conflict { source, destination, left }
        }
        Outcome::Failed { why, .. } => Outcome::Failed { why, left },
        other => other,
    }
}

/// Moves one session (see the module documentation).
async fn move_one(
    src: &mut Client,
    dst: &mut Client,
    id: &str,
    to_node: &str,
    args: &DrainArgs,
) -> Outcome {
    let failed = |step: &str, s: &tonic::Status| Outcome::Failed {
        why: format!("{step}: {:?}: {}", s.code(), s.message()),
        left: String::new(),
    };
    for attempt in 1..=2 {
        let req = pb::ExportSessionRequest {
            session_id: id.into(),
            include_samples: !args.no_samples,
            seal_seconds: args.seal_secs,
        };
        let export = match src.export_session(req).await {
            Ok(r) => r.into_inner(),
            Err(s) => return settle(src, id, to_node, failed("export", &s)).await,
        };
        let version = export.version;
        let receipt = match dst.import_session(pb::ImportSessionRequest { data: export.data }).await
        {
            Ok(r) => r.into_inner().import_receipt,
            Err(s) if s.code() == Code::AlreadyExists => {
                let destination = get(dst, id).await.map_or(0, |d| d.version);
                let conflict =
                    Outcome::Conflict { source: version, destination, left: String::new() };
                return settle(src, id, to_node, conflict).await;
            }
            Err(s) => return settle(src, id, to_node, failed("import", &s)).await,
        };
        let done = pb::CompleteMoveRequest {
            session_id: id.into(),
            moved_to: to_node.into(),
            version,
            import_receipt: receipt,
        };
        match src.complete_move(done).await {
            Ok(_) => return Outcome::Moved { version },
            Err(s) if s.code() == Code::Aborted && attempt == 1 => {
                println!("retrying {id}: {}", s.message());
            }
            Err(s) => {
                let step = "completing the move (the copy on the destination is kept)";
                return settle(src, id, to_node, failed(step, &s)).await;
            }
        }
    }
    let why = "the source adapted past the export twice (is --seal-secs shorter than an import?)";
    settle(src, id, to_node, Outcome::Failed { why: why.into(), left: String::new() }).await
}

/// After the moves: every session the destination holds under the source's node id must
/// be redirected there by the source. Confirmed, restored (the source had no trace of
/// it: moved back to the source and out again, so its redirect is proven like any other)
/// and wrong (printed) counts.
async fn check_redirects(
    src: &mut Client,
    dst: &mut Client,
    from_node: &str,
    to_node: &str,
    args: &DrainArgs,
) -> (usize, usize, usize) {
    let listed = match dst.list_sessions(pb::ListSessionsRequest {}).await {
        Ok(r) => r.into_inner().sessions,
        Err(s) => {
            println!(
                "cannot check the redirects: ListSessions on the destination: {:?}: {}",
                s.code(),
                s.message()
            );
            return (0, 0, 1);
        }
    };
    let (mut confirmed, mut restored, mut wrong) = (0, 0, 0);
    for s in listed.iter().filter(|s| s.id.split_once('.').is_some_and(|(n, _)| n == from_node)) {
        match get(src, &s.id).await {
            // Live on the source too: an unfinished move, reported by the loop above.
            Ok(_) => {}
            Err(e)
                if e.code() == Code::FailedPrecondition
                    && owner_of(&e).as_deref() == Some(to_node) =>
            {
                confirmed += 1;
            }
            Err(e) if e.code() == Code::NotFound => {
                match restore(src, dst, &s.id, to_node, args).await {
                    Ok(version) => {
                        restored += 1;
                        println!(
                            "restored the redirect of {} (version {version} on node {to_node})",
                            s.id
                        );
                    }
                    Err(why) => {
                        wrong += 1;
                        println!("failed {}: on the destination only and the source has no redirect; restoring it: {why}", s.id);
                    }
                }
            }
            Err(e) => {
                wrong += 1;
                println!(
                    "wrong redirect {}: the destination holds it but the source says {:?}: {}",
                    s.id,
                    e.code(),
                    e.message()
                );
            }
        }
    }
    (confirmed, restored, wrong)
}

/// Gives back its redirect to a session only the destination holds: exported from the
/// destination (sealed), imported on the source, and moved out again, so CompleteMove
/// checks the destination's receipt as for any move. Both seals are lifted at the end.
async fn restore(
    src: &mut Client,
    dst: &mut Client,
    id: &str,
    to_node: &str,
    args: &DrainArgs,
) -> Result<u64, String> {
    let step = |what: &'static str| {
        move |s: tonic::Status| format!("{what}: {:?}: {}", s.code(), s.message())
    };
    let back = pb::ExportSessionRequest {
        session_id: id.into(),
        include_samples: false,
        seal_seconds: args.seal_secs,
    };
    let result = async {
        let back = dst
            .export_session(back)
            .await
            .map_err(step("export from the destination"))?
            .into_inner();
        src.import_session(pb::ImportSessionRequest { data: back.data })
            .await
            .map_err(step("import on the source"))?;
        match move_one(src, dst, id, to_node, args).await {
            Outcome::Moved { version } => Ok(version),
            other => Err(format!("{other:?}")),
        }
    }
    .await;
    let _ = dst.unseal_session(pb::UnsealSessionRequest { session_id: id.into() }).await;
    result
}
