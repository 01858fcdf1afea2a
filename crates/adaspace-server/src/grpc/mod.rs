//! The `adaspace.v1.ActionSpace` service: request handling over the session registry.
//!
//! NearestActions is the hot path. Per request it validates in `convert`, loads the
//! session's current set through an arc-swap guard (no lock, no clone of the set),
//! answers every proto-action from that one version using scratch buffers owned by the
//! stream, records into the session's buffer without waiting, and yields the response
//! in request order. It never awaits while holding anything and never touches disk.
//! The stream is a plain `map` over the inbound stream: no task or channel hop.

pub mod auth;
pub mod convert;
pub mod status;

use std::{
    future::Future,
    pin::Pin,
    sync::Arc,
    task::{Context, Poll},
    time::{Duration, Instant},
};

use tokio::sync::watch;
use tokio_stream::{wrappers::BroadcastStream, Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::{
    metric,
    session::{
        check_policy, decode_export, encode_export, moves, NewSession, NodeId, Registry, Session,
        SessionError, SessionEvent,
    },
};
use adaspace_core::Scratch;
use adaspace_proto::v1::{self as pb, action_space_server::ActionSpace};

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

/// The service. Cheap to clone: everything is shared.
#[derive(Debug, Clone)]
pub struct Service {
    registry: Arc<Registry>,
    draining: watch::Receiver<bool>,
}

impl Service {
    /// `draining` turns true when the server starts shutting down: open streams then
    /// end with UNAVAILABLE so clients reconnect elsewhere.
    pub fn new(registry: Arc<Registry>, draining: watch::Receiver<bool>) -> Self {
        Self { registry, draining }
    }

    fn until_drained<T: Send + 'static>(
        &self,
        s: impl Stream<Item = Result<T, Status>> + Send + 'static,
    ) -> BoxStream<T> {
        let mut rx = self.draining.clone();
        let drained = Box::pin(async move {
            // An error means the server is gone, which is a drain too.
            let _ = rx.wait_for(|d| *d).await;
        });
        Box::pin(UntilDrained { inner: Box::pin(s), drained, done: false })
    }
}

/// Ends a response stream with UNAVAILABLE when the server drains.
struct UntilDrained<T> {
    inner: BoxStream<T>,
    drained: Pin<Box<dyn Future<Output = ()> + Send>>,
    done: bool,
}

impl<T> Stream for UntilDrained<T> {
    type Item = Result<T, Status>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        if self.done {
            return Poll::Ready(None);
        }
        if self.drained.as_mut().poll(cx).is_ready() {
            self.done = true;
            return Poll::Ready(Some(Err(Status::unavailable("the server is shutting down"))));
        }
        let item = self.inner.as_mut().poll_next(cx);
        if matches!(item, Poll::Ready(None | Some(Err(_)))) {
            self.done = true;
        }
        item
    }
}

/// Per-stream state of NearestActions: the session last used (so a stream on one
/// session does no registry lookup per request), and buffers reused for its life.
struct Answerer {
    registry: Arc<Registry>,
    session: Option<Arc<Session>>,
    unit: Vec<f64>,
    scratch: Scratch,
    hint: usize,
    queries: metrics::Counter,
    recorded: metrics::Counter,
    ok: metrics::Counter,
    failed: metrics::Counter,
    latency: metrics::Histogram,
    batch: metrics::Histogram,
}

impl Answerer {
    fn new(registry: Arc<Registry>) -> Self {
        let hint = registry.hint();
        Self {
            registry,
            session: None,
            unit: Vec::new(),
            scratch: Scratch::default(),
            hint,
            queries: metrics::counter!(metric::QUERIES),
            recorded: metrics::counter!(metric::RECORDED_SAMPLES),
            ok: metrics::counter!(metric::REQUESTS, "outcome" => "ok"),
            failed: metrics::counter!(metric::REQUESTS, "outcome" => "error"),
            latency: metrics::histogram!(metric::REQUEST_SECONDS),
            batch: metrics::histogram!(metric::BATCH_SIZE),
        }
    }

    fn answer(&mut self, req: pb::NearestActionsRequest) -> pb::NearestActionsResponse {
        let started = Instant::now();
        let resp = match self.try_answer(&req) {
            Ok(resp) => {
                self.ok.increment(1);
                resp
            }
            Err(e) => {
                self.failed.increment(1);
                pb::NearestActionsResponse {
                    request_id: req.request_id,
                    error: Some(status::rpc_status(&e)),
                    ..Default::default()
                }
            }
        };
        self.latency.record(started.elapsed().as_secs_f64());
        resp
    }

    fn try_answer(
        &mut self,
        req: &pb::NearestActionsRequest,
    ) -> Result<pb::NearestActionsResponse, SessionError> {
        let cached =
            self.session.as_ref().is_some_and(|s| s.id() == req.session_id && !s.is_deleted());
        if !cached {
            self.session = None;
            self.session = Some(self.registry.get(&req.session_id)?);
        }
        let session = self.session.as_ref().expect("set above");
        if cached {
            // `get` marked it used; a cached session is marked here.
            session.touch();
        }
        let set = session.current();
        let q = convert::query(req, session, &set, self.registry.limits(), &mut self.unit)?;
        let answer = session.answer(&set, &self.unit, q.k, &mut self.scratch);
        drop(set);
        self.queries.increment(q.rows as u64);
        self.batch.record(q.rows as f64);
        if q.record {
            self.hint = self.hint.wrapping_add(1);
            let kept = session.record(&self.unit, self.hint);
            self.recorded.increment(kept);
        }
        Ok(pb::NearestActionsResponse {
            request_id: req.request_id,
            version: answer.version,
            k: q.k as u32,
            k_truncated: q.k_truncated,
            actions: answer.actions,
            keys: answer.keys,
            distances: answer.distances,
            error: None,
        })
    }
}

/// Adapt calls whose deadline leaves less than this are refused at once rather than
/// started: even a small adaptation (feed, update, exact error, persist) takes a few
/// milliseconds, and the answer must beat tonic's own timer at the deadline.
const MIN_ADAPT_TIME: Duration = Duration::from_millis(50);

/// The `grpc-timeout` header as a duration (gRPC over HTTP/2: digits and a unit).
fn grpc_timeout<T>(req: &Request<T>) -> Option<Duration> {
    let v = req.metadata().get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = v.split_at(v.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

#[tonic::async_trait]
impl ActionSpace for Service {
    async fn create_session(
        &self,
        req: Request<pb::CreateSessionRequest>,
    ) -> Result<Response<pb::Session>, Status> {
        let new = NewSession::try_from((req.get_ref(), self.registry.limits()))?;
        let session = self.registry.create(new).await?;
        Ok(Response::new(pb::Session::from(&*session)))
    }

    async fn get_session(
        &self,
        req: Request<pb::GetSessionRequest>,
    ) -> Result<Response<pb::Session>, Status> {
        let session = self.registry.get(&req.get_ref().session_id)?;
        Ok(Response::new(pb::Session::from(&*session)))
    }

    async fn list_sessions(
        &self,
        _: Request<pb::ListSessionsRequest>,
    ) -> Result<Response<pb::ListSessionsResponse>, Status> {
        let sessions = self.registry.list().iter().map(|s| pb::Session::from(&**s)).collect();
        Ok(Response::new(pb::ListSessionsResponse { sessions }))
    }

    async fn delete_session(
        &self,
        req: Request<pb::DeleteSessionRequest>,
    ) -> Result<Response<pb::DeleteSessionResponse>, Status> {
        self.registry.delete(&req.get_ref().session_id).await?;
        Ok(Response::new(pb::DeleteSessionResponse {}))
    }

    async fn update_session(
        &self,
        req: Request<pb::UpdateSessionRequest>,
    ) -> Result<Response<pb::Session>, Status> {
        let req = req.into_inner();
        let session = self.registry.get(&req.session_id)?;
        // An absent policy is refused, not read as "the defaults": the policy replaces
        // the old one whole, and a client that forgot it would silently turn a manual
        // session into an auto one.
        let Some(policy) = req.policy.as_ref() else {
            return Err(SessionError::Missing { field: "policy" }.into());
        };
        let built = session.policy().split;
        let policy = convert::policy_from_proto(Some(policy), session.spec().dims(), Some(built))?;
        session.check_unsealed()?;
        check_policy(&policy, session.spec())?;
        session.set_policy(policy);
        tracing::info!(id = %session.id(), ?policy, "policy updated");
        Ok(Response::new(pb::Session::from(&*session)))
    }

    type NearestActionsStream = BoxStream<pb::NearestActionsResponse>;

    async fn nearest_actions(
        &self,
        req: Request<Streaming<pb::NearestActionsRequest>>,
    ) -> Result<Response<Self::NearestActionsStream>, Status> {
        let mut answerer = Answerer::new(self.registry.clone());
        let out = req.into_inner().map(move |item| item.map(|r| answerer.answer(r)));
        Ok(Response::new(self.until_drained(out)))
    }

    async fn adapt(
        &self,
        req: Request<pb::AdaptRequest>,
    ) -> Result<Response<pb::AdaptReport>, Status> {
        // Answer a little before the client's deadline, so the client gets our
        // DEADLINE_EXCEEDED (and its message) rather than tonic's CANCELLED, which its
        // own timer sends at the deadline itself.
        let deadline =
            grpc_timeout(&req).map(|d| d.saturating_sub(d / 20 + Duration::from_millis(2)));
        let req = req.into_inner();
        let session = self.registry.get(&req.session_id)?;
        let max_iterations = convert::max_iterations_of(&req)?;
        if deadline.is_some_and(|d| d < MIN_ADAPT_TIME) {
            return Err(SessionError::DeadlineTooShort {
                id: session.id().to_owned(),
                min_ms: MIN_ADAPT_TIME.as_millis() as u64,
            }
            .into());
        }
        let work = session.adapt_now(max_iterations);
        let report = match deadline {
            Some(d) => tokio::time::timeout(d, work)
                .await
                .map_err(|_| SessionError::Deadline { id: session.id().to_owned() })??,
            None => work.await?,
        };
        Ok(Response::new(convert::adapt_report(session.id(), report)))
    }

    async fn get_action_set(
        &self,
        req: Request<pb::GetActionSetRequest>,
    ) -> Result<Response<pb::ActionSet>, Status> {
        let session = self.registry.get(&req.get_ref().session_id)?;
        Ok(Response::new(convert::action_set(session.id(), &session.current())))
    }

    type WatchActionSetStream = BoxStream<pb::ActionSetEvent>;

    async fn watch_action_set(
        &self,
        req: Request<pb::WatchActionSetRequest>,
    ) -> Result<Response<Self::WatchActionSetStream>, Status> {
        let req = req.into_inner();
        let session = self.registry.get(&req.session_id)?;
        let id = session.id().to_owned();
        let include = req.include_points;
        let events = session.subscribe();
        // Subscribed first, checked second: a deletion between the lookup and the
        // subscription would otherwise leave the watcher waiting for an event already sent.
        if session.is_deleted() {
            return Err(SessionError::NotFound { id }.into());
        }
        let events = BroadcastStream::new(events)
            // A watcher that lags misses the intermediate swaps; the next event still
            // carries the newest version. A deletion ends the stream with NOT_FOUND
            // (`UntilDrained` ends after an error), so a client tells it from a clean end.
            .filter_map(move |e| match e {
                Ok(SessionEvent::Deleted) => {
                    Some(Err(Status::not_found(format!("session {id} was deleted"))))
                }
                Ok(SessionEvent::Swapped(ev)) => Some(Ok(pb::ActionSetEvent {
                    session_id: id.clone(),
                    version: ev.set.version(),
                    points: ev.set.len() as u64,
                    mean_error_before: ev.mean_error_before,
                    mean_error_after: ev.mean_error_after,
                    swapped_at: Some(convert::timestamp(ev.swapped_at_ms)),
                    action_set: include.then(|| convert::action_set(&id, &ev.set)),
                })),
                _ => None,
            });
        Ok(Response::new(self.until_drained(events)))
    }

    async fn get_stats(
        &self,
        req: Request<pb::GetStatsRequest>,
    ) -> Result<Response<pb::SessionStats>, Status> {
        let session = self.registry.get(&req.get_ref().session_id)?;
        let s = session.stats();
        let c = s.counters;
        Ok(Response::new(pb::SessionStats {
            session_id: session.id().to_owned(),
            queries: c.queries,
            recorded_samples: c.recorded_samples,
            buffer_fill: s.buffer_fill,
            buffer_capacity: s.buffer_capacity,
            adaptations: c.adaptations,
            swaps: c.swaps,
            refused_swaps: c.refused_swaps,
            last_mean_error: c.last_mean_error,
            best_mean_error: c.best_mean_error,
            version: s.version,
            points: s.points,
            last_swap_at: (c.last_swap_at_ms > 0).then(|| convert::timestamp(c.last_swap_at_ms)),
            resolution_p50: s.distances.resolution,
            reach_p50: s.distances.reach,
            persist_failures: s.persist_failures,
            last_schedule_decision: convert::schedule_decision(s.schedule.last_decision) as i32,
            skipped_adaptations: s.schedule.skipped,
            schedule_error_rise: s.schedule.error_rise,
        }))
    }

    async fn get_server_info(
        &self,
        _: Request<pb::GetServerInfoRequest>,
    ) -> Result<Response<pb::ServerInfo>, Status> {
        let (sessions, points) = self.registry.load();
        let limits = self.registry.limits();
        Ok(Response::new(pb::ServerInfo {
            node_id: self.registry.node().map(|n| n.to_string()).unwrap_or_default(),
            sessions: sessions as u64,
            points_in_use: points,
            max_total_points: limits.max_total_points,
            max_sessions: limits.max_sessions as u64,
            version: env!("CARGO_PKG_VERSION").to_owned(),
        }))
    }

    async fn export_session(
        &self,
        req: Request<pb::ExportSessionRequest>,
    ) -> Result<Response<pb::SessionExport>, Status> {
        let req = req.into_inner();
        if req.seal_seconds > moves::MAX_SEAL_SECS {
            return Err(SessionError::OutOfRange {
                field: "seal_seconds",
                got: req.seal_seconds.into(),
                min: 0,
                max: moves::MAX_SEAL_SECS.into(),
            }
            .into());
        }
        let session = self.registry.get(&req.session_id)?;
        let (record, samples) = session.export(req.include_samples, req.seal_seconds).await?;
        let source = self.registry.node().map(|n| n.to_string()).unwrap_or_default();
        let version = record.version;
        let data =
            encode_export(&record, &source, samples, session.move_key()).map_err(|source| {
                SessionError::Persist { id: session.id().to_owned(), cause: source }
            })?;
        tracing::info!(id = %session.id(), version, seal_secs = req.seal_seconds, "session exported");
        Ok(Response::new(pb::SessionExport {
            session_id: session.id().to_owned(),
            version,
            source_node: source,
            data,
        }))
    }

    async fn import_session(
        &self,
        req: Request<pb::ImportSessionRequest>,
    ) -> Result<Response<pb::Session>, Status> {
        let exported = decode_export(&req.get_ref().data)?;
        let (session, receipt) = self.registry.import_moved(exported).await?;
        let mut answer = pb::Session::from(&*session);
        answer.import_receipt = receipt;
        Ok(Response::new(answer))
    }

    async fn complete_move(
        &self,
        req: Request<pb::CompleteMoveRequest>,
    ) -> Result<Response<pb::DeleteSessionResponse>, Status> {
        let req = req.into_inner();
        let to = NodeId::new(&req.moved_to).map_err(SessionError::from)?;
        self.registry.complete_move(&req.session_id, &to, req.version, &req.import_receipt).await?;
        Ok(Response::new(pb::DeleteSessionResponse {}))
    }

    async fn unseal_session(
        &self,
        req: Request<pb::UnsealSessionRequest>,
    ) -> Result<Response<pb::Session>, Status> {
        let session = self.registry.unseal(&req.get_ref().session_id)?;
        Ok(Response::new(pb::Session::from(&*session)))
    }

    type PingStream = BoxStream<pb::PingResponse>;

    async fn ping(
        &self,
        req: Request<Streaming<pb::PingRequest>>,
    ) -> Result<Response<Self::PingStream>, Status> {
        let out = req.into_inner().map(|item| {
            item.map(|r| pb::PingResponse { request_id: r.request_id, payload: r.payload })
        });
        Ok(Response::new(self.until_drained(out)))
    }
}
