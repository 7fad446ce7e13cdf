//! The HTTP surface in process: the real router (`tower::ServiceExt::oneshot`, no socket, the
//! client's address given as `MockConnectInfo`) over a real job store in a temporary file and a
//! real Zenoh session with no cells on it. Each request a client can get wrong is answered with
//! the status and the JSON error naming the field; with a read token, every read of job and cell
//! data needs it (or the write token) and the page and API description stay open.

use axum::body::Body;
use axum::extract::connect_info::MockConnectInfo;
use axum::http::{Method, Request, StatusCode, header};
use edgetrace_gateway::auth::Auth;
use edgetrace_gateway::error::MAX_BODY_BYTES;
use edgetrace_gateway::routes;
use edgetrace_gateway::state::AppState;
use edgetrace_gateway::{fleet, metrics, runner, store};
use serde_json::Value;
use std::net::SocketAddr;
use std::sync::Arc;
use tower::ServiceExt;

const TOKEN: &str = "router-test-token-0123456789";
const READ_TOKEN: &str = "router-read-token-0123456789";
const JSON: Option<&str> = Some("application/json");

/// The client address every request comes from.
fn client() -> MockConnectInfo<SocketAddr> {
    MockConnectInfo(SocketAddr::from(([127, 0, 0, 1], 40000)))
}

/// The gateway's router over a fresh store and a session alone on loopback.
async fn app(dir: &tempfile::TempDir) -> axum::Router {
    app_with(dir, Auth::with_token(TOKEN)).await
}

/// The same with these tokens.
async fn app_with(dir: &tempfile::TempDir, auth: Auth) -> axum::Router {
    let store = Arc::new(store::JobStore::open(&dir.path().join("jobs.db")).unwrap());
    let bus = edgetrace_bus::Bus::open(
        &Default::default(),
        &edgetrace_gateway::GATEWAY.parse().unwrap(),
    )
    .await
    .unwrap();
    let fleet = fleet::Fleet::new(Arc::new(metrics::Metrics::new()));
    let runner = runner::Runner::new(bus, store.clone());
    routes::router(
        AppState {
            store,
            runner,
            fleet,
        },
        auth,
    )
    .layer(client())
}

/// Sends one request; returns the status and the body as JSON (Null if it is not JSON).
async fn call(
    app: &axum::Router,
    method: Method,
    path: &str,
    token: Option<&str>,
    content_type: Option<&str>,
    body: impl Into<Body>,
) -> (StatusCode, Value) {
    let mut request = Request::builder().method(method).uri(path);
    if let Some(token) = token {
        request = request.header(header::AUTHORIZATION, format!("Bearer {token}"));
    }
    if let Some(content_type) = content_type {
        request = request.header(header::CONTENT_TYPE, content_type);
    }
    let response = app
        .clone()
        .oneshot(request.body(body.into()).unwrap())
        .await
        .unwrap();
    let status = response.status();
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

/// POSTs `body` as JSON to /v1/jobs with the token.
async fn post_job(app: &axum::Router, body: &str) -> (StatusCode, Value) {
    let body = body.to_string();
    call(app, Method::POST, "/v1/jobs", Some(TOKEN), JSON, body).await
}

/// The status and the `field` of an error answer.
fn status_and_field(answer: &(StatusCode, Value)) -> (StatusCode, Option<&str>) {
    (answer.0, answer.1["field"].as_str())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_request_is_refused_with_its_status_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let app = app(&dir).await;
    let job = r#"{"cell": "cell-1"}"#;

    // The token.
    for token in [None, Some("not-the-token-0123456789")] {
        let answer = call(&app, Method::POST, "/v1/jobs", token, JSON, job).await;
        let expected = (StatusCode::UNAUTHORIZED, Some("Authorization"));
        assert_eq!(status_and_field(&answer), expected, "{}", answer.1);
    }
    // The body.
    let (status, body) = post_job(&app, "{not json").await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert!(body["error"].as_str().unwrap().contains("JSON"), "{body}");
    for (body, status, field) in [
        (r#"{"mode": "acute"}"#, StatusCode::BAD_REQUEST, "cell"),
        (r#"{"cell": 7}"#, StatusCode::BAD_REQUEST, "cell"),
        (
            r#"{"cell": "cell-1", "mode": "sideways"}"#,
            StatusCode::UNPROCESSABLE_ENTITY,
            "mode",
        ),
        (r#"{"cell": "no-such-cell"}"#, StatusCode::NOT_FOUND, "cell"),
    ] {
        let answer = post_job(&app, body).await;
        assert_eq!(
            status_and_field(&answer),
            (status, Some(field)),
            "{body}: {}",
            answer.1
        );
        assert!(answer.1["error"].is_string(), "{}", answer.1);
    }
    let huge = format!(
        r#"{{"cell": "cell-1", "pad": "{}"}}"#,
        "x".repeat(MAX_BODY_BYTES)
    );
    let (status, body) = post_job(&app, &huge).await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{body}");
    assert!(body["error"].is_string(), "{body}");
    let plain = Some("text/plain");
    let answer = call(&app, Method::POST, "/v1/jobs", Some(TOKEN), plain, job).await;
    let expected = (StatusCode::UNSUPPORTED_MEDIA_TYPE, Some("Content-Type"));
    assert_eq!(status_and_field(&answer), expected, "{}", answer.1);

    // Paths and methods.
    let (status, body) = call(&app, Method::PUT, "/v1/jobs", Some(TOKEN), JSON, job).await;
    assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED, "{body}");
    let (status, body) = call(&app, Method::PUT, "/v1/jobs", None, JSON, job).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED, "{body}");
    let (status, body) = call(&app, Method::GET, "/v1/nothing-here", None, None, "").await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{body}");
    assert!(body["error"].is_string(), "{body}");
    for path in ["/v1/jobs/no-such-job", "/v1/jobs/no-such-job/result.csv"] {
        let answer = call(&app, Method::GET, path, None, None, "").await;
        let expected = (StatusCode::NOT_FOUND, Some("id"));
        assert_eq!(status_and_field(&answer), expected, "{path}: {}", answer.1);
    }
    let cancel = "/v1/jobs/no-such-job/cancel";
    let (status, body) = call(&app, Method::POST, cancel, Some(TOKEN), None, "").await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{body}");

    // None of that created a job.
    let (status, body) = call(&app, Method::GET, "/v1/jobs", None, None, "").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body["jobs"].as_array().map(Vec::len), Some(0), "{body}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reads_are_open_and_documented() {
    let dir = tempfile::tempdir().unwrap();
    let app = app(&dir).await;
    let (status, cells) = call(&app, Method::GET, "/v1/cells", None, None, "").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(cells["cells"].as_array().map(Vec::len), Some(0), "{cells}");
    let (status, doc) = call(&app, Method::GET, "/openapi.json", None, None, "").await;
    assert_eq!(status, StatusCode::OK);
    for path in ["/v1/jobs", "/v1/jobs/{id}", "/v1/cells", "/v1/estop"] {
        assert!(doc["paths"][path].is_object(), "{path} undocumented");
    }
}

/// `GET /v1/jobs/{id}/recording.mcap`: 404 for an unknown job, 409 while the job has not
/// ended (its file is completed when it ends), the bytes once it has, and 404 naming why when
/// an ended job has none.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_jobs_recording_downloads_once_the_job_has_ended() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(store::JobStore::open(&dir.path().join("jobs.db")).unwrap());
    let bus = edgetrace_bus::Bus::open(
        &Default::default(),
        &edgetrace_gateway::GATEWAY.parse().unwrap(),
    )
    .await
    .unwrap();
    let settings = edgetrace_gateway::recorder::RecordingSettings {
        dir: dir.path().join("recordings"),
        frame_interval_s: 1.0,
    };
    let runner = runner::Runner::new(bus, store.clone()).with_recording(Some(settings.clone()));
    let app = routes::router(
        AppState {
            store: store.clone(),
            runner,
            fleet: fleet::Fleet::new(Arc::new(metrics::Metrics::new())),
        },
        Auth::with_token(TOKEN),
    )
    .layer(client());
    let get = |path: String| {
        let app = app.clone();
        async move {
            let response = app
                .oneshot(Request::get(path).body(Body::empty()).unwrap())
                .await
                .unwrap();
            let status = response.status();
            let kind = response.headers().get(header::CONTENT_TYPE).cloned();
            let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
                .await
                .unwrap();
            (status, kind, bytes)
        }
    };
    let (status, _, body) = get("/v1/jobs/no-such-job/recording.mcap".into()).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{body:?}");

    let job = store
        .create(
            &"cell-1".parse().unwrap(),
            edgetrace_proto::v1::TraceMode::Acute,
        )
        .unwrap();
    let path = format!("/v1/jobs/{}/recording.mcap", job.id);
    let (status, _, body) = get(path.clone()).await;
    assert_eq!(status, StatusCode::CONFLICT);
    let error: Value = serde_json::from_slice(&body).unwrap();
    assert!(
        error["error"].as_str().unwrap().contains("queued"),
        "{error}"
    );

    store
        .finish(&job.id, store::JobState::Failed, None, Some("test"))
        .unwrap();
    let (status, _, body) = get(path.clone()).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let error: Value = serde_json::from_slice(&body).unwrap();
    assert!(
        error["error"]
            .as_str()
            .unwrap()
            .contains("has no recording"),
        "{error}"
    );

    std::fs::create_dir_all(&settings.dir).unwrap();
    std::fs::write(settings.path_of(&job.id), b"\x89MCAP0\r\n...").unwrap();
    let (status, kind, body) = get(path).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(kind.unwrap(), "application/octet-stream");
    assert!(body.starts_with(b"\x89MCAP0\r\n"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_read_token_reads_need_it_and_the_page_stays_open() {
    let dir = tempfile::tempdir().unwrap();
    let app = app_with(&dir, Auth::with_token(TOKEN).with_read_token(READ_TOKEN)).await;
    for path in [
        "/",
        "/dashboard.js",
        "/dashboard.css",
        "/openapi.json",
        "/docs",
    ] {
        let (status, _) = call(&app, Method::GET, path, None, None, "").await;
        assert_eq!(status, StatusCode::OK, "{path}");
    }
    for path in [
        "/v1/jobs",
        "/v1/cells",
        "/metrics",
        "/v1/jobs/no-such-job",
        "/v1/jobs/no-such-job/events",
        "/v1/jobs/no-such-job/result.csv",
        "/v1/jobs/no-such-job/recording.mcap",
        "/v1/cells/cell-1/snapshot.png",
    ] {
        let (status, body) = call(&app, Method::GET, path, None, None, "").await;
        assert_eq!(
            status_and_field(&(status, body.clone())),
            (StatusCode::UNAUTHORIZED, Some("Authorization")),
            "{path}: {body}"
        );
        let (status, _) = call(&app, Method::HEAD, path, None, None, "").await;
        assert_eq!(status, StatusCode::UNAUTHORIZED, "HEAD {path}");
    }
    // A wrong token, in the header or the query (two: fewer than would throttle the address).
    let wrong = "not-the-read-token-0123456789";
    let answer = call(&app, Method::GET, "/v1/jobs", Some(wrong), None, "").await;
    assert_eq!(
        status_and_field(&answer),
        (StatusCode::UNAUTHORIZED, Some("Authorization"))
    );
    let query = format!("/v1/cells?access_token={wrong}");
    let answer = call(&app, Method::GET, &query, None, None, "").await;
    assert_eq!(
        status_and_field(&answer),
        (StatusCode::UNAUTHORIZED, Some("access_token"))
    );
    // The read token or the write token, in the header or the query.
    for token in [READ_TOKEN, TOKEN] {
        for path in ["/v1/jobs", "/v1/cells", "/metrics"] {
            let (status, _) = call(&app, Method::GET, path, Some(token), None, "").await;
            assert_eq!(status, StatusCode::OK, "{path}");
            let query = format!("{path}?access_token={token}");
            let (status, _) = call(&app, Method::GET, &query, None, None, "").await;
            assert_eq!(status, StatusCode::OK, "{query}");
        }
    }
    let (status, _) = call(
        &app,
        Method::GET,
        "/v1/jobs/no-such-job",
        Some(READ_TOKEN),
        None,
        "",
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    // The read token changes nothing.
    let job = r#"{"cell": "cell-1"}"#;
    let answer = call(&app, Method::POST, "/v1/jobs", Some(READ_TOKEN), JSON, job).await;
    assert_eq!(answer.0, StatusCode::FORBIDDEN, "{}", answer.1);
    let (status, _) = call(&app, Method::POST, "/v1/estop", Some(READ_TOKEN), None, "").await;
    assert_eq!(status, StatusCode::FORBIDDEN);
    let query = format!("/v1/estop?access_token={TOKEN}");
    let (status, _) = call(&app, Method::POST, &query, None, None, "").await;
    assert_eq!(
        status,
        StatusCode::UNAUTHORIZED,
        "a write token in the query"
    );
}
