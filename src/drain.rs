//! `adaspace drain --target ADDR --to ADDR`: moves every session of one replica to another,
//! for node maintenance. Per session, in this order, so a crash at any point loses
//! nothing:
//!
//! 1. `ExportSession` on the source, sealed (`--seal-secs`): the source keeps answering
//!    queries from the exported version but no longer adapts it, so the copy stays exact.
//! 2. `ImportSession` on the destination: persisted there before it answers OK. Until
//!    step 3 nobody is routed to the copy (the id still names the source, which still
//!    serves it).
//! 3. `CompleteMove` on the source: a redirect to the destination is written to the
//!    source's data directory, then the session is deleted there. From then on a call
//!    reaching the source gets FAILED_PRECONDITION naming the destination, and routing
//!    clients retry there; versions continue from the exported one.
//!
//! A crash after 1: the seal lapses and the source goes on. After 2: the session is on
//! both; a rerun finds it on the destination (ALREADY_EXISTS) and, if the versions
//! agree, completes the move; if the source adapted in between (the seal lapsed), it is
//! reported as a conflict and left on the source, which still serves it.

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
    #[arg(long)]
    pub to: String,
    /// How long each session stays sealed (not adapting) on the source while it moves.
    #[arg(long, default_value_t = 60)]
    pub seal_secs: u32,
    /// Leave the buffered samples behind (they are moved by default).
    #[arg(long)]
    pub no_samples: bool,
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
    #[error(
        "{failed} of {total} sessions were not moved (see above); they still serve on the source"
    )]
    Incomplete { failed: usize, total: usize },
}

/// What happened to one session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    Moved {
        version: u64,
    },
    /// On both replicas with different versions after an earlier, interrupted drain.
    Conflict {
        source: u64,
        destination: u64,
    },
    Failed {
        why: String,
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

/// Drains `args.target` into `args.to`, printing one line per session and a summary.
pub async fn run(args: &DrainArgs) -> Result<(), DrainError> {
    let mut src = connect(&args.target, &args.dial).await?;
    let mut dst = connect(&args.to, &args.dial).await?;
    let info = |c: &mut ActionSpaceClient<Channel>| {
        let mut c = c.clone();
        async move { c.get_server_info(pb::GetServerInfoRequest {}).await }
    };
    let from_node = info(&mut src).await.map_err(rpc(&args.target, "GetServerInfo"))?;
    let to_node = info(&mut dst).await.map_err(rpc(&args.to, "GetServerInfo"))?;
    let (from_node, to_node) = (from_node.into_inner().node_id, to_node.into_inner().node_id);
    if to_node.is_empty() {
        return Err(DrainError::NoNodeId { url: args.to.clone() });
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
    let total = sessions.len();
    let mut moved = 0;
    let mut failed = 0;
    for s in sessions {
        let outcome = move_one(&mut src, &mut dst, &s.id, &to_node, args).await;
        match &outcome {
            Outcome::Moved { version } => {
                moved += 1;
                println!("moved {} (version {version})", s.id);
            }
            Outcome::Conflict { source, destination } => {
                failed += 1;
                println!(
                    "conflict {}: version {source} on the source, {destination} on the \
                     destination; left on the source (delete the destination's copy and rerun)",
                    s.id
                );
            }
            Outcome::Failed { why } => {
                failed += 1;
                println!("failed {}: {why}; left on the source", s.id);
            }
        }
    }
    let from = if from_node.is_empty() { "(no node id)".to_owned() } else { from_node };
    println!(
        "drained node {from} into node {to_node}: {total} sessions, {moved} moved, {failed} not moved"
    );
    if failed > 0 {
        return Err(DrainError::Incomplete { failed, total });
    }
    Ok(())
}

async fn move_one(
    src: &mut ActionSpaceClient<Channel>,
    dst: &mut ActionSpaceClient<Channel>,
    id: &str,
    to_node: &str,
    args: &DrainArgs,
) -> Outcome {
    let failed = |step: &str, s: tonic::Status| Outcome::Failed {
        why: format!("{step}: {:?}: {}", s.code(), s.message()),
    };
    let req = pb::ExportSessionRequest {
        session_id: id.into(),
        include_samples: !args.no_samples,
        seal_seconds: args.seal_secs,
    };
    let export = match src.export_session(req).await {
        Ok(r) => r.into_inner(),
        // Deleted (or expired) since the listing also lands here: reported, not fatal.
        Err(s) => return failed("export", s),
    };
    let version = export.version;
    match dst.import_session(pb::ImportSessionRequest { data: export.data }).await {
        Ok(_) => {}
        Err(s) if s.code() == Code::AlreadyExists => {
            // An earlier drain got this far: the copy there is good if it is this version.
            match dst.get_session(pb::GetSessionRequest { session_id: id.into() }).await {
                Ok(there) if there.get_ref().version == version => {}
                Ok(there) => {
                    return Outcome::Conflict {
                        source: version,
                        destination: there.get_ref().version,
                    }
                }
                Err(s) => return failed("checking the destination's copy", s),
            }
        }
        Err(s) => return failed("import", s),
    }
    let done = pb::CompleteMoveRequest { session_id: id.into(), moved_to: to_node.into() };
    match src.complete_move(done).await {
        Ok(_) => Outcome::Moved { version },
        Err(s) => failed("completing the move (the copy on the destination is kept)", s),
    }
}
