//! Bearer tokens for the API, and the slowing down of wrong ones. The write token guards
//! mutating requests (every method but GET, HEAD and OPTIONS); the read token, when one is
//! configured, guards reads (GET and HEAD) of every path but the [`OPEN_PATHS`]: the dashboard's
//! page and assets, the OpenAPI document and the docs page. The write token grants reads too. A
//! token comes as `Authorization: Bearer <token>`; a read may instead carry it as the query
//! parameter `access_token` (RFC 6750 §2.3), for what a browser cannot put a header on (an
//! EventSource, a download link). A missing token is a 401, a wrong one a 401 counted against
//! the client's IP address, the read token on a write a 403; an address that sent too many
//! wrong tokens gets 429 with `Retry-After` ([`crate::throttle`]) for every request that needs a
//! token. With no token configured the gateway is open (development mode); with a write token
//! only, reads are open.

use crate::config::AuthConfig;
use crate::error::ApiError;
use crate::throttle::{self, Throttle};
use axum::extract::rejection::ExtensionRejection;
use axum::extract::{ConnectInfo, Query, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, Uri, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use parking_lot::Mutex;
use serde::Deserialize;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Shortest token accepted: a short one is guessable.
pub const MIN_TOKEN_CHARS: usize = 16;
/// The query parameter a read may carry its token in.
pub const QUERY_PARAMETER: &str = "access_token";
/// What anyone may read, whatever tokens are configured: the dashboard's page and its assets
/// (the data they show comes from guarded endpoints), the OpenAPI document and the docs page.
pub const OPEN_PATHS: &[&str] = &[
    "/",
    "/dashboard.js",
    "/dashboard.css",
    "/openapi.json",
    "/docs",
];

/// Which token a request needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// None.
    Open,
    /// The read token or the write token, when a read token is configured.
    Read,
    /// The write token.
    Write,
}

/// Which token a request with this method and path needs. A path not listed open is guarded,
/// so a new endpoint is never open by accident (nor is an unknown path: its 404 needs the token
/// the same way).
pub fn access(method: &Method, path: &str) -> Access {
    match *method {
        Method::OPTIONS => Access::Open,
        Method::GET | Method::HEAD if OPEN_PATHS.contains(&path) => Access::Open,
        Method::GET | Method::HEAD => Access::Read,
        _ => Access::Write,
    }
}

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// It carried no token (where it may be carried).
    Missing,
    /// The token, in `field`, is none of the gateway's, or the header is not `Bearer <token>`:
    /// counted against the client's address.
    Wrong {
        field: &'static str,
        message: &'static str,
    },
    /// The read token, on a request that needs the write token.
    ReadOnly,
    /// A token both in the header and in the query.
    Twice,
    /// The client's address sent too many wrong tokens: refused for this long still.
    Throttled(Duration),
}

impl Refusal {
    /// Whether this counts as a guess against the client's address.
    pub fn is_guess(&self) -> bool {
        matches!(self, Self::Wrong { .. })
    }

    fn to_error(&self) -> ApiError {
        let field = |status, field, message: String| ApiError::field(status, field, message);
        match self {
            Self::Missing => field(
                StatusCode::UNAUTHORIZED,
                "Authorization",
                format!(
                    "this request needs an Authorization: Bearer <token> header (a read may carry the token as ?{QUERY_PARAMETER}= instead)"
                ),
            ),
            Self::Wrong {
                field: name,
                message,
            } => field(StatusCode::UNAUTHORIZED, name, message.to_string()),
            Self::ReadOnly => field(
                StatusCode::FORBIDDEN,
                "Authorization",
                "this token grants reads only; this request needs the write token".into(),
            ),
            Self::Twice => field(
                StatusCode::BAD_REQUEST,
                QUERY_PARAMETER,
                format!(
                    "give the token once: in the Authorization header or as ?{QUERY_PARAMETER}=, not both"
                ),
            ),
            Self::Throttled(retry) => field(
                StatusCode::TOO_MANY_REQUESTS,
                "Authorization",
                format!(
                    "too many wrong tokens from this address; retry in {} s",
                    retry_after_s(*retry)
                ),
            ),
        }
    }
}

/// Whole seconds to wait, rounded up, at least 1 (what `Retry-After` says).
fn retry_after_s(retry: Duration) -> u64 {
    (retry.as_secs() + u64::from(retry.subsec_nanos() > 0)).max(1)
}

impl IntoResponse for Refusal {
    fn into_response(self) -> Response {
        let challenge = match &self {
            Self::Wrong { .. } => Some(r#"Bearer error="invalid_token""#),
            Self::ReadOnly => Some(r#"Bearer error="insufficient_scope""#),
            Self::Missing => Some("Bearer"),
            Self::Twice | Self::Throttled(_) => None,
        };
        let mut response = self.to_error().into_response();
        let headers = response.headers_mut();
        if let Some(challenge) = challenge {
            headers.insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static(challenge),
            );
        }
        if let Self::Throttled(retry) = self {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(retry_after_s(retry)));
        }
        response
    }
}

/// The API's tokens (none: development mode) and the wrong tokens each address sent.
#[derive(Clone, Default)]
pub struct Auth {
    write: Option<Arc<str>>,
    read: Option<Arc<str>>,
    throttle: Arc<Mutex<Throttle>>,
}

/// Why the `[auth]` section yields no usable tokens.
#[derive(Debug, thiserror::Error)]
pub enum AuthConfigError {
    #[error("[auth] set {env_key} or {file_key}, not both")]
    Both {
        env_key: &'static str,
        file_key: &'static str,
    },
    #[error("[auth] {key}: environment variable {var} is not set")]
    Unset { key: &'static str, var: String },
    #[error("[auth] {key}: reading {path}: {source}")]
    Unreadable {
        key: &'static str,
        path: String,
        source: std::io::Error,
    },
    #[error("[auth] {key}: the token must have at least {MIN_TOKEN_CHARS} characters")]
    Short { key: &'static str },
    #[error("[auth] {key}: the token must not contain spaces or control characters")]
    BadCharacters { key: &'static str },
    #[error(
        "[auth] a read token (read_token_env or read_token_file) needs a write token (token_env or token_file): reads would be guarded while anyone could start jobs and e-stop cells"
    )]
    ReadWithoutWrite,
    #[error("[auth] the read token must differ from the write token")]
    SameTokens,
}

/// One token source of `[auth]`: the environment variable or file named by `env_key` or
/// `file_key`, or `None` when neither is set.
fn token_from(
    (env_key, var): (&'static str, &Option<String>),
    (file_key, path): (&'static str, &Option<String>),
    env: &impl Fn(&str) -> Option<String>,
    read_file: &impl Fn(&str) -> std::io::Result<String>,
) -> Result<Option<String>, AuthConfigError> {
    let token = match (var, path) {
        (None, None) => return Ok(None),
        (Some(_), Some(_)) => return Err(AuthConfigError::Both { env_key, file_key }),
        (Some(var), None) => env(var).ok_or_else(|| AuthConfigError::Unset {
            key: env_key,
            var: var.clone(),
        })?,
        (None, Some(path)) => read_file(path).map_err(|source| AuthConfigError::Unreadable {
            key: file_key,
            path: path.clone(),
            source,
        })?,
    };
    let token = token.trim();
    let key = if var.is_some() { env_key } else { file_key };
    if token.chars().count() < MIN_TOKEN_CHARS {
        return Err(AuthConfigError::Short { key });
    }
    if token.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(AuthConfigError::BadCharacters { key });
    }
    Ok(Some(token.to_string()))
}

impl Auth {
    pub fn open() -> Self {
        Self::default()
    }

    /// Mutating requests need `token`; reads are open.
    pub fn with_token(token: &str) -> Self {
        Self {
            write: Some(token.into()),
            ..Self::default()
        }
    }

    /// Reads need `token` too (or the write token).
    pub fn with_read_token(self, token: &str) -> Self {
        Self {
            read: Some(token.into()),
            ..self
        }
    }

    /// No token at all: anyone may do anything.
    pub fn is_open(&self) -> bool {
        self.write.is_none()
    }

    /// Whether reads need a token.
    pub fn guards_reads(&self) -> bool {
        self.read.is_some()
    }

    /// Resolves the `[auth]` section; `env` and `read_file` are the environment and the file
    /// system (passed in so the rules can be tested). A source that is configured but yields no
    /// usable token is an error: a deployment that asked for auth never runs open by accident.
    pub fn from_config(
        config: &AuthConfig,
        env: impl Fn(&str) -> Option<String>,
        read_file: impl Fn(&str) -> std::io::Result<String>,
    ) -> Result<Self, AuthConfigError> {
        let write = token_from(
            ("token_env", &config.token_env),
            ("token_file", &config.token_file),
            &env,
            &read_file,
        )?;
        let read = token_from(
            ("read_token_env", &config.read_token_env),
            ("read_token_file", &config.read_token_file),
            &env,
            &read_file,
        )?;
        match (write, read) {
            (None, None) => Ok(Self::open()),
            (Some(write), None) => Ok(Self::with_token(&write)),
            (None, Some(_)) => Err(AuthConfigError::ReadWithoutWrite),
            (Some(write), Some(read)) if write == read => Err(AuthConfigError::SameTokens),
            (Some(write), Some(read)) => Ok(Self::with_token(&write).with_read_token(&read)),
        }
    }

    /// Whether a request that needs `access` is checked at all.
    fn checks(&self, access: Access) -> bool {
        match access {
            Access::Open => false,
            Access::Read => self.read.is_some(),
            Access::Write => self.write.is_some(),
        }
    }

    /// Whether a request that needs `access`, with this `Authorization` header value and this
    /// `access_token` query parameter, may proceed.
    pub fn verify(
        &self,
        access: Access,
        authorization: Option<&str>,
        query_token: Option<&str>,
    ) -> Result<(), Refusal> {
        if !self.checks(access) {
            return Ok(());
        }
        let (given, field) = match (authorization, query_token) {
            (Some(_), Some(_)) => return Err(Refusal::Twice),
            (Some(header), None) => {
                let token = header
                    .get(..7)
                    .filter(|scheme| scheme.eq_ignore_ascii_case("bearer "))
                    .map(|_| header[7..].trim())
                    .ok_or(Refusal::Wrong {
                        field: "Authorization",
                        message: "the Authorization header must be \"Bearer <token>\"",
                    })?;
                (token, "Authorization")
            }
            (None, Some(token)) if access == Access::Read => (token, QUERY_PARAMETER),
            (None, _) => return Err(Refusal::Missing),
        };
        let is = |token: &Option<Arc<str>>| {
            token
                .as_ref()
                .is_some_and(|t| constant_time_eq(given.as_bytes(), t.as_bytes()))
        };
        match (is(&self.write), is(&self.read), access) {
            (true, _, _) | (false, true, Access::Read) => Ok(()),
            (false, true, _) => Err(Refusal::ReadOnly),
            (false, false, _) => Err(Refusal::Wrong {
                field,
                message: "the bearer token is wrong",
            }),
        }
    }

    /// The whole check of one request from `client` at `now`: refused while its address is
    /// throttled, and a wrong token counted against it.
    fn admit(
        &self,
        access: Access,
        client: SocketAddr,
        authorization: Option<&str>,
        query_token: Option<&str>,
        now: Instant,
    ) -> Result<(), Refusal> {
        let mut throttle = self.throttle.lock();
        throttle
            .check(client.ip(), now)
            .map_err(Refusal::Throttled)?;
        let verdict = self.verify(access, authorization, query_token);
        if verdict.as_ref().is_err_and(Refusal::is_guess)
            && let Some(block) = throttle.failed(client.ip(), now)
        {
            tracing::warn!(
                client = %client.ip(),
                "{} or more wrong API tokens within {:?}: refusing this address for {block:?}",
                throttle::THRESHOLD,
                throttle::WINDOW
            );
        }
        verdict
    }
}

/// Compares without an early exit, so the time taken does not tell how much of a guess matched.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[derive(Deserialize)]
struct TokenQuery {
    access_token: Option<String>,
}

/// The `access_token` query parameter, if the query has one (and parses).
fn query_token(uri: &Uri) -> Option<String> {
    Query::<TokenQuery>::try_from_uri(uri)
        .ok()
        .and_then(|Query(q)| q.access_token)
}

/// The middleware: lets a request through only with the token it needs, from an address not
/// throttled. The client's address comes from `ConnectInfo`: a router served without it
/// refuses every request that needs a token rather than throttle nobody.
pub async fn require_token(
    State(auth): State<Auth>,
    client: Result<ConnectInfo<SocketAddr>, ExtensionRejection>,
    request: Request,
    next: Next,
) -> Response {
    let access = access(request.method(), request.uri().path());
    if !auth.checks(access) {
        return next.run(request).await;
    }
    let Ok(ConnectInfo(client)) = client else {
        return ApiError::internal("a request without its client's address: the router is served without ConnectInfo<SocketAddr>").into_response();
    };
    let authorization = request
        .headers()
        .get(header::AUTHORIZATION)
        .map(|v| v.to_str().unwrap_or(""));
    let query = query_token(request.uri());
    match auth.admit(
        access,
        client,
        authorization,
        query.as_deref(),
        Instant::now(),
    ) {
        Ok(()) => next.run(request).await,
        Err(refusal) => refusal.into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: &str = "s3cret-token-0123456789";
    const READ: &str = "read-only-token-0123456789";

    fn config(env: Option<&str>, file: Option<&str>) -> AuthConfig {
        AuthConfig {
            token_env: env.map(str::to_string),
            token_file: file.map(str::to_string),
            ..AuthConfig::default()
        }
    }

    fn no_file(_: &str) -> std::io::Result<String> {
        Err(std::io::Error::from(std::io::ErrorKind::NotFound))
    }

    fn bearer(token: &str) -> String {
        format!("Bearer {token}")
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
            auth.verify(Access::Write, Some(&bearer(TOKEN)), None)
                .is_ok()
        );
        let from_file =
            Auth::from_config(&config(None, Some("/t")), env, |_| Ok(format!("{TOKEN}\n")))
                .unwrap();
        assert!(
            from_file
                .verify(Access::Write, Some(&bearer(TOKEN)), None)
                .is_ok()
        );
        let unset = Auth::from_config(&config(Some("OTHER"), None), env, no_file)
            .err()
            .unwrap()
            .to_string();
        assert!(unset.contains("OTHER"), "{unset}");
        assert!(
            Auth::from_config(&config(None, Some("/t")), env, no_file)
                .err()
                .unwrap()
                .to_string()
                .contains("/t")
        );
        assert!(
            Auth::from_config(&config(Some("EDGETRACE_TOKEN"), Some("/t")), env, no_file).is_err()
        );
        let short = |_: &str| Some("short".to_string());
        assert!(Auth::from_config(&config(Some("X"), None), short, no_file).is_err());
    }

    #[test]
    fn the_read_token_follows_the_same_rules_and_needs_a_write_token() {
        let env = |name: &str| match name {
            "EDGETRACE_TOKEN" => Some(TOKEN.to_string()),
            "EDGETRACE_READ_TOKEN" => Some(READ.to_string()),
            "SHORT" => Some("short".to_string()),
            _ => None,
        };
        let with_read = |read_env: Option<&str>, read_file: Option<&str>| AuthConfig {
            read_token_env: read_env.map(str::to_string),
            read_token_file: read_file.map(str::to_string),
            ..config(Some("EDGETRACE_TOKEN"), None)
        };
        let auth = Auth::from_config(&with_read(Some("EDGETRACE_READ_TOKEN"), None), env, no_file)
            .unwrap();
        assert!(auth.guards_reads());
        assert!(auth.verify(Access::Read, Some(&bearer(READ)), None).is_ok());
        let from_file = Auth::from_config(&with_read(None, Some("/r")), env, |_| {
            Ok(format!(" {READ}\n"))
        })
        .unwrap();
        assert!(from_file.verify(Access::Read, None, Some(READ)).is_ok());
        for (config, names) in [
            (with_read(Some("UNSET"), None), "UNSET"),
            (with_read(None, Some("/r")), "/r"),
            (
                with_read(Some("EDGETRACE_READ_TOKEN"), Some("/r")),
                "not both",
            ),
            (with_read(Some("SHORT"), None), "read_token_env"),
            (with_read(Some("EDGETRACE_TOKEN"), None), "differ"),
            (
                AuthConfig {
                    read_token_env: Some("EDGETRACE_READ_TOKEN".into()),
                    ..AuthConfig::default()
                },
                "needs a write token",
            ),
        ] {
            let e = Auth::from_config(&config, env, no_file)
                .err()
                .unwrap()
                .to_string();
            assert!(e.contains(names), "{config:?}: {e}");
        }
    }

    #[test]
    fn each_request_needs_the_token_of_its_kind() {
        use Access::{Open, Read, Write};
        let open = Auth::open();
        let writes = Auth::with_token(TOKEN);
        let both = Auth::with_token(TOKEN).with_read_token(READ);
        let wrong = "wrong-token-0123456789";
        let header = |t: &str| Some(bearer(t));
        let refusal = |auth: &Auth, access, h: Option<String>, q: Option<&str>| {
            auth.verify(access, h.as_deref(), q).err()
        };
        // Development mode, and reads with no read token: nothing is checked, not even a wrong
        // token.
        for access in [Open, Read, Write] {
            assert_eq!(refusal(&open, access, header(wrong), None), None);
        }
        assert_eq!(refusal(&writes, Read, None, None), None);
        assert_eq!(refusal(&writes, Read, header(wrong), None), None);
        assert_eq!(refusal(&both, Open, header(wrong), None), None);
        // Reads with a read token: it, or the write token, in the header or the query.
        for token in [READ, TOKEN] {
            assert_eq!(refusal(&both, Read, header(token), None), None);
            assert_eq!(refusal(&both, Read, None, Some(token)), None);
        }
        assert_eq!(
            refusal(&both, Read, Some(format!("bearer {READ}")), None),
            None
        );
        assert_eq!(refusal(&both, Read, None, None), Some(Refusal::Missing));
        let wrong_in = |field| Refusal::Wrong {
            field,
            message: "the bearer token is wrong",
        };
        assert_eq!(
            refusal(&both, Read, header(wrong), None),
            Some(wrong_in("Authorization"))
        );
        assert_eq!(
            refusal(&both, Read, None, Some(wrong)),
            Some(wrong_in(QUERY_PARAMETER))
        );
        assert_eq!(
            refusal(&both, Read, header(READ), Some(READ)),
            Some(Refusal::Twice)
        );
        // Writes: only the write token, only in the header.
        for auth in [&writes, &both] {
            assert_eq!(refusal(auth, Write, header(TOKEN), None), None);
            assert_eq!(refusal(auth, Write, None, None), Some(Refusal::Missing));
            assert_eq!(
                refusal(auth, Write, None, Some(TOKEN)),
                Some(Refusal::Missing)
            );
            for bad in [TOKEN.to_string(), bearer(&format!("{TOKEN}x"))] {
                let refused = refusal(auth, Write, Some(bad.clone()), None).unwrap();
                assert!(refused.is_guess(), "{bad}: {refused:?}");
            }
        }
        assert_eq!(
            refusal(&both, Write, header(READ), None),
            Some(Refusal::ReadOnly)
        );
        assert!(!Refusal::ReadOnly.is_guess() && !Refusal::Missing.is_guess());
    }

    #[test]
    fn what_stays_open_is_the_page_and_the_api_description() {
        use Access::{Open, Read, Write};
        for path in OPEN_PATHS {
            assert_eq!(access(&Method::GET, path), Open, "{path}");
            assert_eq!(access(&Method::HEAD, path), Open, "{path}");
            assert_eq!(access(&Method::POST, path), Write, "{path}");
        }
        for path in [
            "/v1/jobs",
            "/v1/jobs/x",
            "/v1/jobs/x/events",
            "/v1/jobs/x/result.csv",
            "/v1/jobs/x/recording.mcap",
            "/v1/cells",
            "/v1/cells/cell-1/snapshot.png",
            "/metrics",
            "/docs/",
            "/no-such-path",
        ] {
            assert_eq!(access(&Method::GET, path), Read, "{path}");
        }
        assert_eq!(access(&Method::DELETE, "/v1/jobs/x"), Write);
        assert_eq!(access(&Method::OPTIONS, "/v1/jobs"), Open);
    }

    #[test]
    fn refusals_answer_their_status_challenge_and_retry_after() {
        let response = Refusal::Throttled(Duration::from_millis(4200)).into_response();
        assert_eq!(response.status(), StatusCode::TOO_MANY_REQUESTS);
        assert_eq!(response.headers()[header::RETRY_AFTER], "5");
        assert_eq!(retry_after_s(Duration::ZERO), 1);
        let wrong = Refusal::Wrong {
            field: "Authorization",
            message: "the bearer token is wrong",
        };
        let response = wrong.into_response();
        assert_eq!(response.status(), StatusCode::UNAUTHORIZED);
        assert!(
            response.headers()[header::WWW_AUTHENTICATE]
                .to_str()
                .unwrap()
                .contains("invalid_token")
        );
        assert_eq!(
            Refusal::ReadOnly.into_response().status(),
            StatusCode::FORBIDDEN
        );
    }

    #[test]
    fn wrong_tokens_throttle_their_address_and_no_other() {
        let auth = Auth::with_token(TOKEN).with_read_token(READ);
        let (a, b): (SocketAddr, SocketAddr) = (
            "192.0.2.1:1000".parse().unwrap(),
            "192.0.2.2:1000".parse().unwrap(),
        );
        let now = Instant::now();
        let wrong = bearer("wrong-token-0123456789");
        let try_as = |client, token: &str| auth.admit(Access::Read, client, Some(token), None, now);
        for i in 1..=throttle::THRESHOLD {
            assert!(matches!(try_as(a, &wrong), Err(Refusal::Wrong { .. })));
            // Right tokens from the same address in between reset nothing.
            if i < throttle::THRESHOLD {
                assert_eq!(try_as(a, &bearer(READ)), Ok(()));
            }
        }
        assert!(matches!(
            try_as(a, &bearer(TOKEN)),
            Err(Refusal::Throttled(_))
        ));
        // Another port of the same address is the same client; another address is not.
        let a_again = SocketAddr::new(a.ip(), 2000);
        assert!(matches!(
            try_as(a_again, &bearer(TOKEN)),
            Err(Refusal::Throttled(_))
        ));
        assert_eq!(try_as(b, &bearer(TOKEN)), Ok(()));
        // A request with no token is not a guess.
        for _ in 0..2 * throttle::THRESHOLD {
            assert_eq!(
                auth.admit(Access::Read, b, None, None, now),
                Err(Refusal::Missing)
            );
        }
        assert_eq!(try_as(b, &bearer(READ)), Ok(()));
    }
}
