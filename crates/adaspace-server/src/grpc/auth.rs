//! Bearer-token auth for the ActionSpace service (`--auth-token-file`). Health checks are
//! served outside this interceptor, so probes need no token.

use std::sync::Arc;

use tonic::{service::Interceptor, Request, Status};

/// Checks `authorization: Bearer TOKEN` on every call; without a token, lets all pass.
#[derive(Clone)]
pub struct BearerAuth {
    expected: Option<Arc<[u8]>>,
}

impl std::fmt::Debug for BearerAuth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BearerAuth(..)")
    }
}

impl BearerAuth {
    pub fn new(token: Option<&str>) -> Self {
        Self { expected: token.map(|t| Arc::from(t.as_bytes())) }
    }
}

/// Compares in time that depends on the lengths only, not on where bytes differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl Interceptor for BearerAuth {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else { return Ok(req) };
        let Some(value) = req.metadata().get("authorization") else {
            return Err(Status::unauthenticated("missing authorization: Bearer <token> metadata"));
        };
        let token = value.as_bytes().strip_prefix(b"Bearer ");
        match token {
            Some(t) if same(t, expected) => Ok(req),
            Some(_) => Err(Status::unauthenticated("bearer token is not valid")),
            None => Err(Status::unauthenticated("authorization metadata must be `Bearer <token>`")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn call(header: Option<&str>) -> Result<(), tonic::Code> {
        let mut req = Request::new(());
        if let Some(h) = header {
            req.metadata_mut().insert("authorization", h.parse().unwrap());
        }
        BearerAuth::new(Some("s3cret")).call(req).map(|_| ()).map_err(|s| s.code())
    }

    #[test]
    fn only_the_exact_token_passes() {
        assert_eq!(call(Some("Bearer s3cret")), Ok(()));
        for bad in [
            None,
            Some("Bearer s3cre"),
            Some("Bearer s3cret2"),
            Some("s3cret"),
            Some("Basic s3cret"),
        ] {
            assert_eq!(call(bad), Err(tonic::Code::Unauthenticated), "{bad:?}");
        }
        assert!(BearerAuth::new(None).call(Request::new(())).is_ok());
    }
}
