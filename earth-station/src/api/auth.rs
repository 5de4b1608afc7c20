//! Bearer tokens with two roles: a viewer token reads, the operator token also
//! writes. A request without a valid token is 401 (with `WWW-Authenticate:
//! Bearer`); a write with the viewer token is 403. Tokens are compared in
//! constant time.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{StatusCode, header};

use super::ApiState;
use super::problem::Problem;

/// The run's two tokens.
#[derive(Clone)]
pub struct Tokens {
    operator: String,
    viewer: String,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Tokens(..)")
    }
}

/// What a token allows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// Reads.
    Viewer,
    /// Reads and writes.
    Operator,
}

fn same(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl Tokens {
    /// The operator's and the viewer's tokens.
    pub fn new(operator: &str, viewer: &str) -> Tokens {
        Tokens { operator: operator.to_string(), viewer: viewer.to_string() }
    }

    /// The role of a request's `Authorization` header.
    pub fn role(&self, parts: &Parts) -> Result<Role, Problem> {
        let unauthorized = |d: &str| Problem::new(StatusCode::UNAUTHORIZED, d);
        let Some(value) = parts.headers.get(header::AUTHORIZATION) else {
            return Err(unauthorized("no Authorization header: send `Authorization: Bearer <token>`"));
        };
        let value = value.to_str().map_err(|_| unauthorized("the Authorization header is not text"))?;
        let Some(token) = value.strip_prefix("Bearer ") else {
            return Err(unauthorized("the Authorization header is not `Bearer <token>`"));
        };
        let token = token.trim();
        // Both compared, whatever the first says, so timing tells nothing.
        let (op, view) = (same(token, &self.operator), same(token, &self.viewer));
        match (op, view) {
            (true, _) => Ok(Role::Operator),
            (_, true) => Ok(Role::Viewer),
            _ => Err(unauthorized("the bearer token is not one of this run's")),
        }
    }
}

/// A request with a token that may read.
#[derive(Clone, Copy, Debug)]
pub struct Viewer;

/// A request with the operator's token.
#[derive(Clone, Copy, Debug)]
pub struct Operator;

impl FromRequestParts<ApiState> for Viewer {
    type Rejection = Problem;

    async fn from_request_parts(parts: &mut Parts, state: &ApiState) -> Result<Self, Self::Rejection> {
        state.tokens.role(parts).map(|_| Viewer)
    }
}

impl FromRequestParts<ApiState> for Operator {
    type Rejection = Problem;

    async fn from_request_parts(parts: &mut Parts, state: &ApiState) -> Result<Self, Self::Rejection> {
        match state.tokens.role(parts)? {
            Role::Operator => Ok(Operator),
            Role::Viewer => Err(Problem::new(
                StatusCode::FORBIDDEN,
                "the viewer token reads only: writing needs the operator token",
            )),
        }
    }
}
