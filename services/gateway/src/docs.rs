//! The API's own description: the OpenAPI 3 document generated from the handlers and types
//! (utoipa) at `GET /openapi.json`, and a self-contained docs page at `GET /docs` that renders
//! it (no assets from elsewhere, so it works offline).

use crate::api::{self, JobList};
use crate::cells::{
    self, CellDescription, CellHealth, CellList, EstopFailure, EstopReport, ServiceHealth,
};
use crate::error::ErrorBody;
use crate::events;
use crate::job::TraceModeName;
use crate::request::{JobRequest, Region};
use crate::store::{Job, JobState};
use axum::Json;
use axum::response::Html;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::{Modify, OpenApi};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "edgetrace gateway",
        description = "Trace jobs on robot cells that find and follow workpiece edges. POST requests need `Authorization: Bearer <write token>` when the deployment configures one; reads of jobs, cells, recordings, snapshots and metrics need the read token (or the write one) when the deployment configures one, as that header or as `?access_token=`; repeated wrong tokens from one address are answered 429 with Retry-After. Every error is a JSON body `{\"error\": ..., \"field\": ...}`."
    ),
    paths(
        api::create_job,
        api::list_jobs,
        api::get_job,
        api::cancel_job,
        events::job_events,
        api::result_csv,
        api::result_ply,
        api::recording_mcap,
        cells::list_cells,
        cells::estop_cell,
        cells::estop_fleet,
        cells::metrics,
        crate::dashboard::cell_snapshot,
    ),
    components(schemas(
        Job, JobState, JobRequest, Region, TraceModeName, JobList, ErrorBody, CellList, CellHealth,
        CellDescription, ServiceHealth, EstopReport, EstopFailure
    )),
    modifiers(&BearerAuth),
    tags(
        (name = "jobs", description = "Trace jobs: submit, follow, cancel"),
        (name = "results", description = "A job's traced points as files"),
        (name = "cells", description = "The fleet: health and e-stops"),
        (name = "operations", description = "Metrics"),
    )
)]
pub struct ApiDoc;

/// Declares the bearer-token scheme the mutating paths refer to.
struct BearerAuth;

impl Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
    }
}

/// The OpenAPI document.
pub async fn openapi_json() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

/// The docs page.
pub async fn docs_page() -> Html<&'static str> {
    Html(DOCS_PAGE)
}

/// Lists every path with its methods, parameters, request body and responses, and every schema,
/// rendered by a little inline script from /openapi.json.
const DOCS_PAGE: &str = r##"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>edgetrace gateway API</title>
<style>
body { font: 15px/1.45 system-ui, sans-serif; margin: 2rem auto; max-width: 60rem; padding: 0 1rem; color: #222; }
h2 { border-bottom: 1px solid #ccc; margin-top: 2rem; }
.op { border: 1px solid #ddd; border-radius: 6px; margin: 0.8rem 0; padding: 0.6rem 0.9rem; }
.method { display: inline-block; min-width: 4.5rem; font-weight: bold; text-transform: uppercase; }
.get { color: #06a; } .post { color: #080; } .delete { color: #b00; }
code, pre { font-family: ui-monospace, monospace; font-size: 13px; }
pre { background: #f6f6f6; padding: 0.5rem; overflow-x: auto; }
.lock { color: #a60; font-size: 13px; }
td { padding: 0 0.8rem 0 0; vertical-align: top; }
</style>
</head>
<body>
<h1 id="title">edgetrace gateway API</h1>
<p id="description"></p>
<p>The machine-readable document: <a href="/openapi.json">/openapi.json</a> (OpenAPI 3).</p>
<div id="paths"></div>
<h2>Schemas</h2>
<div id="schemas"></div>
<script>
const el = (tag, attrs = {}, ...children) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  for (const c of children) e.append(c);
  return e;
};
const ref = (schema) => {
  if (!schema) return "";
  if (schema.$ref) return schema.$ref.split("/").pop();
  if (schema.type === "array") return ref(schema.items) + "[]";
  return JSON.stringify(schema);
};
fetch("/openapi.json").then(r => r.json()).then(doc => {
  document.getElementById("title").textContent = doc.info.title + " " + doc.info.version;
  document.getElementById("description").textContent = doc.info.description || "";
  const paths = document.getElementById("paths");
  for (const [path, item] of Object.entries(doc.paths)) {
    for (const [method, op] of Object.entries(item)) {
      const box = el("div", {class: "op"},
        el("span", {class: "method " + method}, method),
        el("code", {}, path), " ",
        op.security ? el("span", {class: "lock"}, "(bearer token)") : "",
        el("p", {}, op.summary || ""), el("p", {}, op.description || ""));
      for (const p of op.parameters || []) box.append(el("div", {}, "parameter ", el("code", {}, p.name), " in " + p.in + ": " + (p.description || "")));
      const body = op.requestBody && op.requestBody.content;
      if (body) for (const [type, c] of Object.entries(body)) box.append(el("div", {}, "body (" + type + "): ", el("code", {}, ref(c.schema))));
      const table = el("table");
      for (const [status, r] of Object.entries(op.responses || {})) {
        const types = Object.entries(r.content || {}).map(([t, c]) => t + " " + ref(c.schema)).join(", ");
        table.append(el("tr", {}, el("td", {}, el("code", {}, status)), el("td", {}, r.description || ""), el("td", {}, el("code", {}, types))));
      }
      box.append(table);
      paths.append(box);
    }
  }
  const schemas = document.getElementById("schemas");
  for (const [name, schema] of Object.entries((doc.components || {}).schemas || {})) {
    schemas.append(el("h3", {id: "schema-" + name}, name), el("pre", {}, JSON.stringify(schema, null, 2)));
  }
}).catch(e => { document.getElementById("paths").textContent = "could not load /openapi.json: " + e; });
</script>
</body>
</html>
"##;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_document_describes_every_route_and_marks_the_mutating_ones() {
        let doc = serde_json::to_value(ApiDoc::openapi()).unwrap();
        let paths = doc["paths"].as_object().unwrap();
        for (path, method) in [
            ("/v1/jobs", "post"),
            ("/v1/jobs", "get"),
            ("/v1/jobs/{id}", "get"),
            ("/v1/jobs/{id}/cancel", "post"),
            ("/v1/jobs/{id}/events", "get"),
            ("/v1/jobs/{id}/result.csv", "get"),
            ("/v1/jobs/{id}/result.ply", "get"),
            ("/v1/cells", "get"),
            ("/v1/cells/{id}/estop", "post"),
            ("/v1/estop", "post"),
            ("/metrics", "get"),
        ] {
            let op = &paths[path][method];
            assert!(op.is_object(), "{method} {path} missing");
            assert_eq!(
                op["security"].is_array(),
                method == "post",
                "{method} {path}: only mutating requests need the token"
            );
        }
        assert_eq!(
            doc["components"]["securitySchemes"]["bearer"]["scheme"],
            "bearer"
        );
        // A job names a cell, or cells and a region: no one field is required by itself.
        let job = &doc["components"]["schemas"]["JobRequest"];
        assert!(job["required"].is_null(), "{}", job["required"]);
        for field in ["cell", "cells", "region", "mode"] {
            assert!(job["properties"][field].is_object(), "{field}");
        }
        // Modes are spelled as the API has always written them.
        assert_eq!(
            doc["components"]["schemas"]["TraceMode"]["enum"],
            serde_json::json!(["acute", "obtuse"])
        );
        assert_eq!(
            job["properties"]["mode"]["$ref"],
            "#/components/schemas/TraceMode"
        );
        let region = &doc["components"]["schemas"]["Region"];
        assert_eq!(region["required"], serde_json::json!(["start", "end"]));
    }
}
