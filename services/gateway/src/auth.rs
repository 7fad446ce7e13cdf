//! Bearer-token auth for mutating requests. Reads (GET, HEAD, OPTIONS) stay open; every other
//! method needs `Authorization: Bearer <token>` when a token is configured, else it gets a 401
//! with a JSON error. With no token configured the gateway is open (development mode).

use crate::config::AuthConfig;
use crate::error::ApiError;
use axum::extract::{Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::sync::Arc;

/// The token mutating requests must carry; `None` means development mode (no auth).
#[derive(Clone, Default)]
pub struct Auth {
    token: Option<Arc<str>>,
}

/// Shortest token accepted: a short one is guessable.
pub const MIN_TOKEN_CHARS: usize = 16;

impl Auth {
    pub fn open() -> Self {
        Self { token: None }
    }

    pub fn with_token(token: &str) -> Self {
        Self {
            token: Some(token.into()),
        }
    }

    pub fn is_open(&self) -> bool {
        self.token.is_none()
    }

    /// Resolves the `[auth]` section; `env` and `read_file` are the environment and the file
    /// system (passed in so the rules can be tested). A source that is configured but yields no
    /// usable token is an error: a deployment that asked for auth never runs open by accident.
    pub fn from_config(
        config: &AuthConfig,
        env: impl Fn(&str) -> Option<String>,
        read_file: impl Fn(&str) -> std::io::Result<String>,
    ) -> Result<Self, String> {
        let token = match (&config.token_env, &config.token_file) {
            (None, None) => return Ok(Self::open()),
            (Some(_), Some(_)) => {
                return Err("[auth] set token_env or token_file, not both".into());
            }
            (Some(var), None) => env(var).ok_or_else(|| {
                format!("[auth] token_env: environment variable {var} is not set")
            })?,
            (None, Some(path)) => {
                read_file(path).map_err(|e| format!("[auth] token_file: reading {path}: {e}"))?
            }
        };
        let token = token.trim();
        if token.chars().count() < MIN_TOKEN_CHARS {
            return Err(format!(
                "[auth] the token must have at least {MIN_TOKEN_CHARS} characters"
            ));
        }
        if token.chars().any(|c| c.is_whitespace() || c.is_control()) {
            return Err("[auth] the token must not contain spaces or control characters".into());
        }
        Ok(Self::with_token(token))
    }

    /// Whether a request with this method and `Authorization` header value may proceed.
    pub fn allows(&self, method: &Method, authorization: Option<&str>) -> Result<(), ApiError> {
        let Some(token) = &self.token else {
            return Ok(());
        };
        if matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS) {
            return Ok(());
        }
        let given = authorization.ok_or_else(|| {
            unauthorized("this request needs an Authorization: Bearer <token> header")
        })?;
        let given = given
            .strip_prefix("Bearer ")
            .ok_or_else(|| unauthorized("the Authorization header must be \"Bearer <token>\""))?;
        if constant_time_eq(given.trim().as_bytes(), token.as_bytes()) {
            Ok(())
        } else {
            Err(unauthorized("the bearer token is wrong"))
        }
    }
}

fn unauthorized(message: &str) -> ApiError {
    ApiError::field(StatusCode::UNAUTHORIZED, "Authorization", message)
}

/// Compares without an early exit, so the time taken does not tell how much of a guess matched.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The middleware: refuses a mutating request without the right token.
pub async fn require_token(State(auth): State<Auth>, request: Request, next: Next) -> Response {
    let authorization = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    match auth.allows(request.method(), authorization) {
        Ok(()) => next.run(request).await,
        Err(e) => {
            let mut response = e.into_response();
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
            response
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: &str = "s3cret-token-0123456789";

    fn config(env: Option<&str>, file: Option<&str>) -> AuthConfig {
        AuthConfig {
            token_env: env.map(str::to_string),
            token_file: file.map(str::to_string),
        }
    }

    fn no_file(_: &str) -> std::io::Result<String> {
        Err(std::io::Error::from(std::io::ErrorKind::NotFound))
    }

    #[test]
    fn the_token_comes_from_the_configured_source_and_a_missing_one_is_an_error() {
        let env = |name: &str| (name == "EDGETRACE_TOKEN").then(|| TOKEN.to_string());
        assert!(
            Auth::from_config(&config(None, None), env, no_file)
                .unwrap()
                .is_open()
        );
        let auth = Auth::from_config(&config(Some("EDGETRACE_TOKEN"), None), env, no_file).unwrap();
        assert!(
            auth.allows(&Method::POST, Some(&format!("Bearer {TOKEN}")))
                .is_ok()
        );
        let from_file =
            Auth::from_config(&config(None, Some("/t")), env, |_| Ok(format!("{TOKEN}\n")))
                .unwrap();
        assert!(
            from_file
                .allows(&Method::DELETE, Some(&format!("Bearer {TOKEN}")))
                .is_ok()
        );
        let unset = Auth::from_config(&config(Some("OTHER"), None), env, no_file)
            .err()
            .unwrap();
        assert!(unset.contains("OTHER"), "{unset}");
        assert!(
            Auth::from_config(&config(None, Some("/t")), env, no_file)
                .err()
                .unwrap()
                .contains("/t")
        );
        assert!(
            Auth::from_config(&config(Some("EDGETRACE_TOKEN"), Some("/t")), env, no_file).is_err()
        );
        let short = |_: &str| Some("short".to_string());
        assert!(Auth::from_config(&config(Some("X"), None), short, no_file).is_err());
    }

    #[test]
    fn mutating_requests_need_the_token_and_reads_do_not() {
        let auth = Auth::with_token(TOKEN);
        assert!(auth.allows(&Method::GET, None).is_ok());
        assert!(auth.allows(&Method::HEAD, None).is_ok());
        for (header, why) in [
            (None, "needs an Authorization"),
            (Some(TOKEN.to_string()), "Bearer <token>"),
            (Some("Bearer wrong-token-0123456789".to_string()), "wrong"),
            (Some(format!("Bearer {TOKEN}x")), "wrong"),
        ] {
            let e = auth.allows(&Method::POST, header.as_deref()).unwrap_err();
            assert_eq!(e.status(), StatusCode::UNAUTHORIZED);
            assert!(e.message().contains(why), "{header:?}: {}", e.message());
        }
        assert!(Auth::open().allows(&Method::POST, None).is_ok());
    }
}
