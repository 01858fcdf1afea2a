//! Per-RPC metrics: a tower layer around the whole gRPC router that counts every call
//! and times it by service, method, call type and gRPC status code, and keeps an
//! open-streams gauge for the streaming methods.
//!
//! The code of a call is read where gRPC puts it: the `grpc-status` header of a
//! trailers-only response (an early error, auth refusals included) or the trailers at
//! the end of the response body. A call whose response is dropped before either (the
//! client cancelled, the connection broke, the grace period ran out) counts as
//! `CANCELLED`. Its time runs from the request's arrival to its status, so for a stream
//! it is the stream's lifetime.
//!
//! Cardinality is bounded by construction: the method table is built from the
//! descriptor sets the server registers (ActionSpace, health, reflection v1 and
//! v1alpha); any other path is counted under `service="unknown", method="unknown"`, so a
//! client cannot mint label values.

use std::{
    collections::HashMap,
    future::Future,
    pin::Pin,
    sync::Arc,
    task::{Context, Poll},
    time::Instant,
};

use http::{HeaderMap, Request, Response};
use http_body::{Body, Frame, SizeHint};
use prost::Message as _;

use crate::metric;

/// How a method streams, as the `type` label says it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CallType {
    Unary,
    ClientStream,
    ServerStream,
    BidiStream,
}

impl CallType {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Unary => "unary",
            Self::ClientStream => "client_stream",
            Self::ServerStream => "server_stream",
            Self::BidiStream => "bidi_stream",
        }
    }

    fn streams(self) -> bool {
        self != Self::Unary
    }
}

/// The labels of one method.
#[derive(Debug)]
pub struct Method {
    pub service: String,
    pub method: String,
    pub kind: CallType,
}

/// The known methods by HTTP/2 path (`/package.Service/Method`).
#[derive(Debug)]
pub struct Methods {
    by_path: HashMap<String, Arc<Method>>,
    unknown: Arc<Method>,
}

impl Methods {
    /// Every method of the services in `sets` (encoded `FileDescriptorSet`s). A set that
    /// does not decode contributes nothing (its calls count as `unknown`).
    pub fn from_descriptor_sets(sets: &[&[u8]]) -> Self {
        let mut by_path = HashMap::new();
        for bytes in sets {
            let Ok(set) = prost_types::FileDescriptorSet::decode(*bytes) else { continue };
            for file in &set.file {
                for service in &file.service {
                    let full = match file.package() {
                        "" => service.name().to_owned(),
                        p => format!("{p}.{}", service.name()),
                    };
                    for m in &service.method {
                        let kind = match (m.client_streaming(), m.server_streaming()) {
                            (false, false) => CallType::Unary,
                            (true, false) => CallType::ClientStream,
                            (false, true) => CallType::ServerStream,
                            (true, true) => CallType::BidiStream,
                        };
                        let method =
                            Method { service: full.clone(), method: m.name().to_owned(), kind };
                        by_path.insert(format!("/{full}/{}", m.name()), Arc::new(method));
                    }
                }
            }
        }
        let unknown = Arc::new(Method {
            service: "unknown".into(),
            method: "unknown".into(),
            kind: CallType::Unary,
        });
        Self { by_path, unknown }
    }

    fn lookup(&self, path: &str) -> Arc<Method> {
        self.by_path.get(path).unwrap_or(&self.unknown).clone()
    }

    /// Every known method.
    pub fn iter(&self) -> impl Iterator<Item = &Method> {
        self.by_path.values().map(|m| &**m)
    }

    /// Registers the request counter of every known method with code `OK` (at 0) and
    /// the open-streams gauge of every streaming one (at 0), so dashboards and alerts
    /// see each family before the first call.
    pub fn register_zeroes(&self) {
        for m in self.iter() {
            metrics::counter!(metric::GRPC_REQUESTS, &labels(m, "OK")).absolute(0);
            if m.kind.streams() {
                open_streams(m).set(0.0);
            }
        }
    }
}

fn labels(m: &Method, code: &'static str) -> [(&'static str, String); 4] {
    [
        ("service", m.service.clone()),
        ("method", m.method.clone()),
        ("type", m.kind.as_str().to_owned()),
        ("code", code.to_owned()),
    ]
}

fn open_streams(m: &Method) -> metrics::Gauge {
    metrics::gauge!(metric::GRPC_OPEN_STREAMS, "service" => m.service.clone(),
        "method" => m.method.clone())
}

/// The canonical name of a gRPC status code, as `grpc-status` carries it numerically.
pub fn code_name(code: i32) -> &'static str {
    match code {
        0 => "OK",
        1 => "CANCELLED",
        2 => "UNKNOWN",
        3 => "INVALID_ARGUMENT",
        4 => "DEADLINE_EXCEEDED",
        5 => "NOT_FOUND",
        6 => "ALREADY_EXISTS",
        7 => "PERMISSION_DENIED",
        8 => "RESOURCE_EXHAUSTED",
        9 => "FAILED_PRECONDITION",
        10 => "ABORTED",
        11 => "OUT_OF_RANGE",
        12 => "UNIMPLEMENTED",
        13 => "INTERNAL",
        14 => "UNAVAILABLE",
        15 => "DATA_LOSS",
        16 => "UNAUTHENTICATED",
        // Not a code gRPC defines: one bucket, not a label value per number.
        _ => "UNKNOWN",
    }
}

fn status_of(headers: &HeaderMap) -> Option<&'static str> {
    let v = headers.get("grpc-status")?;
    Some(code_name(v.to_str().ok()?.trim().parse().unwrap_or(2)))
}

/// One call in flight: recorded once, at its status or, failing that, when dropped.
struct Call {
    method: Arc<Method>,
    started: Instant,
    done: bool,
}

impl Call {
    fn start(method: Arc<Method>) -> Self {
        if method.kind.streams() {
            open_streams(&method).increment(1.0);
        }
        Self { method, started: Instant::now(), done: false }
    }

    fn finish(&mut self, code: &'static str) {
        if self.done {
            return;
        }
        self.done = true;
        let m = &*self.method;
        let labels = labels(m, code);
        metrics::counter!(metric::GRPC_REQUESTS, &labels).increment(1);
        metrics::histogram!(metric::GRPC_SECONDS, &labels)
            .record(self.started.elapsed().as_secs_f64());
        if m.kind.streams() {
            open_streams(m).decrement(1.0);
        }
    }
}

impl Drop for Call {
    fn drop(&mut self) {
        self.finish("CANCELLED");
    }
}

/// The layer: `tonic::transport::Server::builder().layer(RpcMetricsLayer::new(..))`.
#[derive(Debug, Clone)]
pub struct RpcMetricsLayer {
    methods: Arc<Methods>,
}

impl RpcMetricsLayer {
    pub fn new(methods: Arc<Methods>) -> Self {
        Self { methods }
    }
}

impl<S> tower_layer::Layer<S> for RpcMetricsLayer {
    type Service = RpcMetrics<S>;

    fn layer(&self, inner: S) -> Self::Service {
        RpcMetrics { inner, methods: self.methods.clone() }
    }
}

/// The service the layer wraps around the router.
#[derive(Debug, Clone)]
pub struct RpcMetrics<S> {
    inner: S,
    methods: Arc<Methods>,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, ReqBody, ResBody> tower_service::Service<Request<ReqBody>> for RpcMetrics<S>
where
    S: tower_service::Service<Request<ReqBody>, Response = Response<ResBody>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    ReqBody: Send + 'static,
{
    type Response = Response<MeteredBody<ResBody>>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Request<ReqBody>) -> Self::Future {
        let mut call = Call::start(self.methods.lookup(req.uri().path()));
        // The clone is the one that was not made ready: swap it in (tower's usual dance).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(async move {
            // An error here is the transport's (tonic's router has none): the call then
            // ends as CANCELLED when `call` drops.
            let (parts, body) = inner.call(req).await?.into_parts();
            if let Some(code) = status_of(&parts.headers) {
                // Trailers-only: the status is already here.
                call.finish(code);
            }
            Ok(Response::from_parts(parts, MeteredBody { inner: body, call }))
        })
    }
}

pin_project_lite::pin_project! {
    /// A response body that records its call's status when the trailers pass through.
    pub struct MeteredBody<B> {
        #[pin]
        inner: B,
        call: Call,
    }
}

impl<B: Body> Body for MeteredBody<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        let this = self.project();
        let frame = std::task::ready!(this.inner.poll_frame(cx));
        match &frame {
            Some(Ok(f)) => {
                if let Some(code) = f.trailers_ref().and_then(status_of) {
                    this.call.finish(code);
                }
            }
            // The body broke off (a reset or a failed encode).
            Some(Err(_)) => this.call.finish("UNKNOWN"),
            // Ended without trailers: tonic always sends them, so this is a body that
            // ended early; Drop would say CANCELLED, which is what the client saw.
            None => this.call.finish("CANCELLED"),
        }
        Poll::Ready(frame)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_method_table_knows_every_rpc_of_the_registered_services() {
        let methods = Methods::from_descriptor_sets(&[
            adaspace_proto::FILE_DESCRIPTOR_SET,
            tonic_health::pb::FILE_DESCRIPTOR_SET,
            tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET,
            tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET,
        ]);
        let nearest = methods.lookup("/adaspace.v1.ActionSpace/NearestActions");
        assert_eq!(
            (nearest.method.as_str(), nearest.kind),
            ("NearestActions", CallType::BidiStream)
        );
        let watch = methods.lookup("/adaspace.v1.ActionSpace/WatchActionSet");
        assert_eq!(watch.kind, CallType::ServerStream);
        assert_eq!(methods.lookup("/adaspace.v1.ActionSpace/GetStats").kind, CallType::Unary);
        assert_eq!(methods.lookup("/grpc.health.v1.Health/Check").service, "grpc.health.v1.Health");
        let alpha =
            methods.lookup("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo");
        assert_eq!(alpha.kind, CallType::BidiStream);
        // A made-up path gets the one shared label set.
        assert_eq!(methods.lookup("/x.Y/Z").method, "unknown");
        assert_eq!(methods.lookup("/adaspace.v1.ActionSpace/Nope").service, "unknown");
    }

    #[test]
    fn status_codes_have_their_canonical_names() {
        assert_eq!(code_name(0), "OK");
        assert_eq!(code_name(5), "NOT_FOUND");
        assert_eq!(code_name(16), "UNAUTHENTICATED");
        assert_eq!(code_name(99), "UNKNOWN");
        let mut h = HeaderMap::new();
        assert_eq!(status_of(&h), None);
        h.insert("grpc-status", "14".parse().unwrap());
        assert_eq!(status_of(&h), Some("UNAVAILABLE"));
    }
}
