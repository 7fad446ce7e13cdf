//! The job store: one SQLite file in WAL mode. Every state change is written before it is
//! acted on, so a gateway that stops at any moment loses no job: on the next start queued jobs
//! are still queued and running ones are still marked running, for the runner to re-attach or
//! fail with the reason. Every write is also announced as a [`JobEvent`] to live subscribers
//! (the Server-Sent Events stream).
//!
//! Jobs are first in, first out: each gets a sequence number from the store as it is written
//! (`seq`, one more than the highest so far, set by a trigger in the same statement, so a row
//! written by any other program gets one too), and every query that picks or lists jobs orders
//! by it. Not by creation time: two jobs submitted within one millisecond have the same
//! `created_ms`.
//!
//! A fleet job (kind "fleet") is one row for the whole edge and one ordinary cell job per part,
//! each naming it as its `parent`; all are written in one transaction. Only cell jobs are
//! dispatched to cells; the fleet job follows its parts.

use crate::job::{JobKind, Target, TraceMode};
use edgetrace_bus::CellId;
use parking_lot::Mutex;
use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};
use tokio::sync::broadcast;
use utoipa::ToSchema;

/// How many events a slow live subscriber may fall behind before it must re-read the store.
const EVENT_BUFFER: usize = 1024;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    /// Every state, in lifecycle order.
    pub const ALL: [JobState; 5] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }

    /// The state of that name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == name)
    }

    pub fn is_terminal(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }
}

/// A job as the gateway keeps it.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    pub id: String,
    /// Where it runs: its cell, or a fleet job's cells (one part each).
    pub target: Target,
    pub mode: TraceMode,
    pub state: JobState,
    /// Milliseconds since the Unix epoch.
    pub created_ms: i64,
    pub updated_ms: i64,
    /// The latest progress report (see [`JobView`]).
    pub progress: Option<serde_json::Value>,
    /// The result, once the job ended (see [`JobView`]).
    pub result: Option<serde_json::Value>,
    /// Why the job failed or was cancelled.
    pub error: Option<String>,
    /// For a part of a fleet job: the fleet job's id.
    pub parent: Option<String>,
    /// A fleet job's plan, or a part's region (see [`JobView`]).
    pub plan: Option<serde_json::Value>,
}

impl Job {
    pub fn kind(&self) -> JobKind {
        self.target.kind()
    }
}

/// A job as the API shows it.
#[derive(Serialize, ToSchema)]
pub struct JobView {
    pub id: String,
    /// The cell the job runs on.
    pub cell: String,
    /// The trace mode: "acute" or "obtuse".
    pub mode: String,
    pub state: JobState,
    /// Milliseconds since the Unix epoch.
    pub created_ms: i64,
    pub updated_ms: i64,
    /// The latest progress report from the cell: phase, fraction, traced_length_m,
    /// observations, message.
    pub progress: Option<serde_json::Value>,
    /// The result, once the job ended (also for failed or cancelled jobs that traced part of the
    /// edge): traced_points_world, accuracy, timing, and the motion's figures: limit_violations,
    /// tool_speed_mm_s, base_moves, max_tool_tilt_deg (the tool axis's largest turn from the
    /// fixed orientation, degrees), mean_tool_axis_off_normal_deg (its mean angle to the
    /// surface normal, degrees; null when no normal was known), still_along_edge_s,
    /// speed_bound (the fastest the traced path's joints allow, and what holds it where) and
    /// uncertainty (the job's own estimate of its error: estimated_rms_mm, its terms, warnings).
    pub result: Option<serde_json::Value>,
    /// Why the job failed or was cancelled.
    pub error: Option<String>,
    /// "cell" (runs on one cell) or "fleet" (split among cells; its parts are cell jobs).
    pub kind: String,
    /// For a part of a fleet job: the fleet job's id.
    pub parent: Option<String>,
    /// For a fleet job: the region, the cells asked for, the parts (cell, job, stretch) and the
    /// planned gaps. For a part: the region of the edge it traces (`start`, `end`, world frame).
    pub plan: Option<serde_json::Value>,
}

impl From<&Job> for JobView {
    fn from(job: &Job) -> Self {
        Self {
            id: job.id.clone(),
            cell: job.target.label(),
            mode: job.mode.name().to_string(),
            state: job.state,
            created_ms: job.created_ms,
            updated_ms: job.updated_ms,
            progress: job.progress.clone(),
            result: job.result.clone(),
            error: job.error.clone(),
            kind: job.kind().as_str().to_string(),
            parent: job.parent.clone(),
            plan: job.plan.clone(),
        }
    }
}

impl Serialize for Job {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        JobView::from(self).serialize(serializer)
    }
}

impl utoipa::PartialSchema for Job {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        JobView::schema()
    }
}

impl ToSchema for Job {
    fn name() -> std::borrow::Cow<'static, str> {
        "Job".into()
    }

    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        JobView::schemas(schemas)
    }
}

/// A part of a fleet job to create: its cell and its plan.
pub struct NewPart {
    pub cell: CellId,
    pub plan: serde_json::Value,
}

/// A change to a job, announced after it was written.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum JobEvent {
    State {
        job_id: String,
        state: JobState,
        error: Option<String>,
    },
    Progress {
        job_id: String,
        progress: serde_json::Value,
    },
}

impl JobEvent {
    pub fn job_id(&self) -> &str {
        match self {
            Self::State { job_id, .. } | Self::Progress { job_id, .. } => job_id,
        }
    }
}

pub struct JobStore {
    connection: Mutex<Connection>,
    events: broadcast::Sender<JobEvent>,
}

fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

const COLUMNS: &str =
    "id, cell, mode, state, created_ms, updated_ms, progress, result, error, kind, parent, plan";

/// A stored value that does not parse: the job, the column, what it holds and why.
#[derive(Debug, thiserror::Error)]
#[error("job {job:?} in the store: column {column} holds {value:?}: {reason}")]
pub struct BadColumn {
    pub job: String,
    pub column: &'static str,
    pub value: String,
    pub reason: String,
}

/// The error for column `i` (`column`) of job `job` holding `value`, which does not parse.
fn bad_column(
    job: &str,
    i: usize,
    column: &'static str,
    value: &str,
    reason: String,
) -> rusqlite::Error {
    rusqlite::Error::FromSqlConversionFailure(
        i,
        rusqlite::types::Type::Text,
        Box::new(BadColumn {
            job: job.to_string(),
            column,
            value: value.to_string(),
            reason,
        }),
    )
}

fn row_to_job(row: &rusqlite::Row) -> rusqlite::Result<Job> {
    let id: String = row.get(0)?;
    let json = |i: usize| -> rusqlite::Result<Option<serde_json::Value>> {
        let text: Option<String> = row.get(i)?;
        Ok(text.and_then(|t| serde_json::from_str(&t).ok()))
    };
    let kind: String = row.get(9)?;
    let kind = JobKind::parse(&kind).ok_or_else(|| {
        bad_column(
            &id,
            9,
            "kind",
            &kind,
            "a job's kind is \"cell\" or \"fleet\"".into(),
        )
    })?;
    let cell: String = row.get(1)?;
    let target = Target::from_label(kind, &cell)
        .map_err(|e| bad_column(&id, 1, "cell", &cell, e.to_string()))?;
    let mode: String = row.get(2)?;
    let mode =
        TraceMode::parse(&mode).map_err(|e| bad_column(&id, 2, "mode", &mode, e.to_string()))?;
    let state: String = row.get(3)?;
    let state = JobState::parse(&state).ok_or_else(|| {
        let valid: Vec<&str> = JobState::ALL.iter().map(|s| s.as_str()).collect();
        bad_column(
            &id,
            3,
            "state",
            &state,
            format!("a job's state is one of {}", valid.join(", ")),
        )
    })?;
    Ok(Job {
        target,
        mode,
        state,
        created_ms: row.get(4)?,
        updated_ms: row.get(5)?,
        progress: json(6)?,
        result: json(7)?,
        error: row.get(8)?,
        parent: row.get(10)?,
        plan: json(11)?,
        id,
    })
}

impl JobStore {
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let mut connection = Connection::open(path)
            .map_err(|e| anyhow::anyhow!("opening the job store {}: {e}", path.display()))?;
        connection.pragma_update(None, "journal_mode", "WAL")?;
        connection.pragma_update(None, "synchronous", "NORMAL")?;
        connection.execute_batch(
            "CREATE TABLE IF NOT EXISTS jobs (
                id TEXT PRIMARY KEY,
                cell TEXT NOT NULL,
                mode TEXT NOT NULL,
                state TEXT NOT NULL,
                created_ms INTEGER NOT NULL,
                updated_ms INTEGER NOT NULL,
                progress TEXT,
                result TEXT,
                error TEXT
            );",
        )?;
        // Stores written before fleet jobs lack their columns.
        let columns: Vec<String> = connection
            .prepare("SELECT name FROM pragma_table_info('jobs')")?
            .query_map([], |row| row.get(0))?
            .collect::<rusqlite::Result<_>>()?;
        for (column, definition) in [
            ("kind", "kind TEXT NOT NULL DEFAULT 'cell'"),
            ("parent", "parent TEXT"),
            ("plan", "plan TEXT"),
        ] {
            if !columns.iter().any(|c| c == column) {
                connection.execute_batch(&format!("ALTER TABLE jobs ADD COLUMN {definition}"))?;
            }
        }
        // Stores written before sequence numbers: their jobs are numbered in the order they were
        // created, ties in the order they were written (rowid).
        if !columns.iter().any(|c| c == "seq") {
            let tx = connection.transaction()?;
            tx.execute_batch(
                "ALTER TABLE jobs ADD COLUMN seq INTEGER;
                 UPDATE jobs SET seq = numbered.n
                 FROM (SELECT rowid AS r, ROW_NUMBER() OVER (ORDER BY created_ms, rowid) AS n FROM jobs) AS numbered
                 WHERE jobs.rowid = numbered.r;",
            )?;
            tx.commit()?;
        }
        connection.execute_batch(
            "CREATE TRIGGER IF NOT EXISTS jobs_numbered AFTER INSERT ON jobs
             FOR EACH ROW WHEN NEW.seq IS NULL
             BEGIN
               UPDATE jobs SET seq = (SELECT COALESCE(MAX(seq), 0) + 1 FROM jobs)
               WHERE rowid = NEW.rowid;
             END;
             CREATE UNIQUE INDEX IF NOT EXISTS jobs_by_seq ON jobs (seq);
             CREATE INDEX IF NOT EXISTS jobs_by_state_seq ON jobs (state, seq);
             DROP INDEX IF EXISTS jobs_by_state;",
        )?;
        Ok(Self {
            connection: Mutex::new(connection),
            events: broadcast::channel(EVENT_BUFFER).0,
        })
    }

    /// Every change written from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<JobEvent> {
        self.events.subscribe()
    }

    fn announce_state(&self, id: &str, state: JobState, error: Option<&str>) {
        // No subscriber is not an error.
        let _ = self.events.send(JobEvent::State {
            job_id: id.to_string(),
            state,
            error: error.map(str::to_string),
        });
    }

    fn with<T>(&self, f: impl FnOnce(&Connection) -> rusqlite::Result<T>) -> anyhow::Result<T> {
        let connection = self.connection.lock();
        Ok(f(&connection)?)
    }

    /// A new queued job on `cell`.
    pub fn create(&self, cell: &CellId, mode: TraceMode) -> anyhow::Result<Job> {
        let id = uuid::Uuid::new_v4().to_string();
        let now = now_ms();
        self.with(|c| {
            c.execute(
                "INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms) VALUES (?1, ?2, ?3, 'queued', ?4, ?4)",
                params![id, cell.as_str(), mode.name(), now],
            )
        })?;
        self.announce_state(&id, JobState::Queued, None);
        self.get(&id)?
            .ok_or_else(|| anyhow::anyhow!("job {id} vanished after insert"))
    }

    /// Creates a fleet job with its `plan`, and one queued cell job per part, atomically.
    /// Returns the fleet job.
    pub fn create_fleet(
        &self,
        mode: TraceMode,
        plan: &serde_json::Value,
        parts: &[NewPart],
    ) -> anyhow::Result<Job> {
        let id = uuid::Uuid::new_v4().to_string();
        let now = now_ms();
        let part_ids: Vec<String> = parts
            .iter()
            .map(|_| uuid::Uuid::new_v4().to_string())
            .collect();
        let label = Target::Fleet(parts.iter().map(|p| p.cell.clone()).collect()).label();
        let mut plan = plan.clone();
        plan["parts"] = serde_json::Value::Array(
            parts
                .iter()
                .zip(&part_ids)
                .map(|(part, job)| {
                    let mut p = part.plan.clone();
                    p["cell"] = part.cell.as_str().into();
                    p["job"] = job.clone().into();
                    p
                })
                .collect(),
        );
        {
            let mut connection = self.connection.lock();
            let tx = connection.transaction()?;
            tx.execute(
                "INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms, kind, plan) VALUES (?1, ?2, ?3, 'queued', ?4, ?4, 'fleet', ?5)",
                params![id, label, mode.name(), now, plan.to_string()],
            )?;
            for (part, part_id) in parts.iter().zip(&part_ids) {
                tx.execute(
                    "INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms, kind, parent, plan) VALUES (?1, ?2, ?3, 'queued', ?4, ?4, 'cell', ?5, ?6)",
                    params![part_id, part.cell.as_str(), mode.name(), now, id, part.plan.to_string()],
                )?;
            }
            tx.commit()?;
        }
        self.announce_state(&id, JobState::Queued, None);
        for part_id in &part_ids {
            self.announce_state(part_id, JobState::Queued, None);
        }
        self.get(&id)?
            .ok_or_else(|| anyhow::anyhow!("job {id} vanished after insert"))
    }

    /// The parts of fleet job `id`, in plan order.
    pub fn parts(&self, id: &str) -> anyhow::Result<Vec<Job>> {
        self.with(|c| {
            let mut statement = c.prepare(&format!(
                "SELECT {COLUMNS} FROM jobs WHERE parent = ?1 ORDER BY seq"
            ))?;
            statement.query_map([id], row_to_job)?.collect()
        })
    }

    /// Fleet jobs that have not ended, oldest first.
    pub fn unfinished_fleet_jobs(&self) -> anyhow::Result<Vec<Job>> {
        self.with(|c| {
            let mut statement = c.prepare(&format!(
                "SELECT {COLUMNS} FROM jobs WHERE kind = 'fleet' AND state IN ('queued', 'running') ORDER BY seq"
            ))?;
            statement.query_map([], row_to_job)?.collect()
        })
    }

    pub fn get(&self, id: &str) -> anyhow::Result<Option<Job>> {
        self.with(|c| {
            c.query_row(
                &format!("SELECT {COLUMNS} FROM jobs WHERE id = ?1"),
                [id],
                row_to_job,
            )
            .optional()
        })
    }

    /// All jobs, newest first.
    pub fn list(&self) -> anyhow::Result<Vec<Job>> {
        self.with(|c| {
            let mut statement =
                c.prepare(&format!("SELECT {COLUMNS} FROM jobs ORDER BY seq DESC"))?;
            statement.query_map([], row_to_job)?.collect()
        })
    }

    /// Cell jobs (those that run on one cell, parts of fleet jobs too) in `state`, oldest first:
    /// the order the dispatcher starts queued ones in.
    pub fn in_state(&self, state: JobState) -> anyhow::Result<Vec<Job>> {
        self.with(|c| {
            let mut statement = c.prepare(&format!(
                "SELECT {COLUMNS} FROM jobs WHERE state = ?1 AND kind = 'cell' ORDER BY seq"
            ))?;
            statement.query_map([state.as_str()], row_to_job)?.collect()
        })
    }

    /// How many jobs are in each state (states with none are left out).
    pub fn count_by_state(&self) -> anyhow::Result<Vec<(JobState, u64)>> {
        let counts: Vec<(String, i64)> = self.with(|c| {
            let mut statement = c.prepare("SELECT state, COUNT(*) FROM jobs GROUP BY state")?;
            statement
                .query_map([], |row| Ok((row.get(0)?, row.get(1)?)))?
                .collect()
        })?;
        counts
            .into_iter()
            .map(|(state, n)| {
                let parsed = JobState::parse(&state).ok_or_else(|| {
                    anyhow::anyhow!(
                        "the job store holds a job in state {state:?}, which is no job state"
                    )
                })?;
                Ok((parsed, n.max(0) as u64))
            })
            .collect()
    }

    /// Moves a job from `from` to `to` only if it is still in `from`; false if it was not (e.g.
    /// a queued job cancelled just before the dispatcher started it).
    pub fn transition(
        &self,
        id: &str,
        from: JobState,
        to: JobState,
        error: Option<&str>,
    ) -> anyhow::Result<bool> {
        let changed = self.with(|c| {
            c.execute(
                "UPDATE jobs SET state = ?3, error = ?4, updated_ms = ?5 WHERE id = ?1 AND state = ?2",
                params![id, from.as_str(), to.as_str(), error, now_ms()],
            )
        })?;
        if changed > 0 {
            self.announce_state(id, to, error);
        }
        Ok(changed > 0)
    }

    pub fn set_progress(&self, id: &str, progress: &serde_json::Value) -> anyhow::Result<()> {
        self.with(|c| {
            c.execute(
                "UPDATE jobs SET progress = ?2, updated_ms = ?3 WHERE id = ?1",
                params![id, progress.to_string(), now_ms()],
            )
        })?;
        let _ = self.events.send(JobEvent::Progress {
            job_id: id.to_string(),
            progress: progress.clone(),
        });
        Ok(())
    }

    /// Ends a running job with its state, result (if any) and reason, in one write.
    pub fn finish(
        &self,
        id: &str,
        state: JobState,
        result: Option<&serde_json::Value>,
        error: Option<&str>,
    ) -> anyhow::Result<()> {
        self.with(|c| {
            c.execute(
                "UPDATE jobs SET state = ?2, result = ?3, error = ?4, updated_ms = ?5 WHERE id = ?1",
                params![
                    id,
                    state.as_str(),
                    result.map(|r| r.to_string()),
                    error,
                    now_ms()
                ],
            )
        })?;
        self.announce_state(id, state, error);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(name: &str) -> CellId {
        name.parse().unwrap()
    }

    #[test]
    fn a_fleet_job_and_its_parts_survive_reopening_and_only_parts_are_dispatched() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jobs.db");
        let fleet = {
            let store = JobStore::open(&path).unwrap();
            let parts = ["cell-1", "cell-2"].map(|name| NewPart {
                cell: cell(name),
                plan: serde_json::json!({"start": [0.0, 0.0, 0.0], "end": [1.0, 0.0, 0.0]}),
            });
            store
                .create_fleet(TraceMode::Acute, &serde_json::json!({"region": {}}), &parts)
                .unwrap()
        };
        let store = JobStore::open(&path).unwrap();
        assert_eq!(
            fleet.target,
            Target::Fleet(vec![cell("cell-1"), cell("cell-2")])
        );
        assert_eq!(
            serde_json::to_value(&fleet).unwrap()["cell"],
            "cell-1,cell-2"
        );
        let parts = store.parts(&fleet.id).unwrap();
        let cells: Vec<Target> = parts.iter().map(|p| p.target.clone()).collect();
        assert_eq!(
            cells,
            [Target::Cell(cell("cell-1")), Target::Cell(cell("cell-2"))]
        );
        assert!(
            parts
                .iter()
                .all(|p| p.parent.as_deref() == Some(fleet.id.as_str()))
        );
        let planned = store.get(&fleet.id).unwrap().unwrap().plan.unwrap();
        assert_eq!(planned["parts"][1]["job"], parts[1].id.as_str());
        assert_eq!(planned["parts"][1]["end"][0], 1.0);
        let queued: Vec<String> = store
            .in_state(JobState::Queued)
            .unwrap()
            .into_iter()
            .map(|j| j.id)
            .collect();
        assert_eq!(queued.len(), 2);
        assert!(!queued.contains(&fleet.id));
        assert_eq!(store.unfinished_fleet_jobs().unwrap()[0].id, fleet.id);
    }

    #[test]
    fn a_store_written_before_fleet_jobs_opens_with_its_jobs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jobs.db");
        {
            let c = Connection::open(&path).unwrap();
            c.execute_batch(
                "CREATE TABLE jobs (id TEXT PRIMARY KEY, cell TEXT NOT NULL, mode TEXT NOT NULL, state TEXT NOT NULL, created_ms INTEGER NOT NULL, updated_ms INTEGER NOT NULL, progress TEXT, result TEXT, error TEXT);
                 INSERT INTO jobs VALUES ('old', 'cell-1', 'acute', 'queued', 1, 1, NULL, NULL, NULL);",
            )
            .unwrap();
        }
        let store = JobStore::open(&path).unwrap();
        let old = store.get("old").unwrap().unwrap();
        assert_eq!((old.kind(), old.parent), (JobKind::Cell, None));
        assert_eq!(store.in_state(JobState::Queued).unwrap().len(), 1);
    }

    /// The ids of the jobs `store` would start, in that order.
    fn queue(store: &JobStore) -> Vec<String> {
        let jobs = store.in_state(JobState::Queued).unwrap();
        jobs.into_iter().map(|j| j.id).collect()
    }

    #[test]
    fn jobs_submitted_within_one_millisecond_start_in_the_order_they_came() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jobs.db");
        let store = JobStore::open(&path).unwrap();
        let first = store.create(&cell("cell-1"), TraceMode::Acute).unwrap().id;
        let second = store.create(&cell("cell-1"), TraceMode::Acute).unwrap().id;
        // Two POSTs within one millisecond, the second's random id sorting first.
        store
            .with(|c| {
                c.execute("UPDATE jobs SET created_ms = 1000, updated_ms = 1000", [])?;
                c.execute("UPDATE jobs SET id = 'b-first' WHERE id = ?1", [&first])?;
                c.execute("UPDATE jobs SET id = 'a-second' WHERE id = ?1", [&second])
            })
            .unwrap();
        // What the queue was ordered by before sequence numbers: the second job first.
        let by_time_then_id: Vec<String> = store
            .with(|c| {
                c.prepare("SELECT id FROM jobs WHERE state = 'queued' ORDER BY created_ms, id")?
                    .query_map([], |row| row.get(0))?
                    .collect()
            })
            .unwrap();
        assert_eq!(by_time_then_id, ["a-second", "b-first"]);
        assert_eq!(queue(&store), ["b-first", "a-second"]);
        let listed: Vec<String> = store.list().unwrap().into_iter().map(|j| j.id).collect();
        assert_eq!(listed, ["a-second", "b-first"], "newest first");
        drop(store);
        let store = JobStore::open(&path).unwrap();
        assert_eq!(queue(&store), ["b-first", "a-second"]);
        let third = store.create(&cell("cell-1"), TraceMode::Acute).unwrap().id;
        assert_eq!(queue(&store), ["b-first", "a-second", third.as_str()]);
    }

    #[test]
    fn a_store_written_before_sequence_numbers_keeps_its_jobs_in_created_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jobs.db");
        {
            let c = Connection::open(&path).unwrap();
            // Written in this order; "late" was created first (the clock was set back), "z" and
            // "a" within one millisecond.
            c.execute_batch(
                "CREATE TABLE jobs (id TEXT PRIMARY KEY, cell TEXT NOT NULL, mode TEXT NOT NULL, state TEXT NOT NULL, created_ms INTEGER NOT NULL, updated_ms INTEGER NOT NULL, progress TEXT, result TEXT, error TEXT, kind TEXT NOT NULL DEFAULT 'cell', parent TEXT, plan TEXT);
                 CREATE INDEX jobs_by_state ON jobs (state, created_ms);
                 INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms) VALUES
                   ('z', 'cell-1', 'acute', 'queued', 5, 5),
                   ('a', 'cell-1', 'acute', 'queued', 5, 5),
                   ('m', 'cell-1', 'acute', 'succeeded', 7, 7),
                   ('late', 'cell-1', 'acute', 'queued', 3, 3);",
            )
            .unwrap();
        }
        let store = JobStore::open(&path).unwrap();
        assert_eq!(queue(&store), ["late", "z", "a"]);
        let new = store.create(&cell("cell-1"), TraceMode::Acute).unwrap().id;
        assert_eq!(queue(&store), ["late", "z", "a", new.as_str()]);
        let listed: Vec<String> = store.list().unwrap().into_iter().map(|j| j.id).collect();
        assert_eq!(listed, [new.as_str(), "m", "a", "z", "late"]);
        drop(store);
        // Opening it again numbers nothing twice; a job written by another program (an older
        // gateway, a script) is numbered too, as the last.
        let store = JobStore::open(&path).unwrap();
        Connection::open(&path)
            .unwrap()
            .execute_batch(
                "INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms) VALUES ('other', 'cell-1', 'acute', 'queued', 1, 1)",
            )
            .unwrap();
        assert_eq!(queue(&store), ["late", "z", "a", new.as_str(), "other"]);
    }

    #[test]
    fn jobs_survive_reopening_in_the_state_they_were_in() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jobs.db");
        let (queued, running, done) = {
            let store = JobStore::open(&path).unwrap();
            let queued = store.create(&cell("cell-1"), TraceMode::Acute).unwrap();
            let running = store.create(&cell("cell-1"), TraceMode::Acute).unwrap();
            let done = store.create(&cell("cell-2"), TraceMode::Acute).unwrap();
            assert!(
                store
                    .transition(&running.id, JobState::Queued, JobState::Running, None)
                    .unwrap()
            );
            store
                .finish(
                    &done.id,
                    JobState::Succeeded,
                    Some(&serde_json::json!({"rms_mm": 1.0})),
                    None,
                )
                .unwrap();
            (queued, running, done)
        };
        let store = JobStore::open(&path).unwrap();
        let ids = |state| -> Vec<String> {
            store
                .in_state(state)
                .unwrap()
                .into_iter()
                .map(|j| j.id)
                .collect()
        };
        assert_eq!(ids(JobState::Queued), vec![queued.id.clone()]);
        assert_eq!(ids(JobState::Running), vec![running.id.clone()]);
        let done = store.get(&done.id).unwrap().unwrap();
        assert_eq!(done.state, JobState::Succeeded);
        assert_eq!(done.result.unwrap()["rms_mm"], 1.0);
        assert_eq!(store.list().unwrap().len(), 3);
        let mut counts = store.count_by_state().unwrap();
        counts.sort_by_key(|(s, _)| s.as_str());
        assert_eq!(
            counts,
            vec![
                (JobState::Queued, 1),
                (JobState::Running, 1),
                (JobState::Succeeded, 1)
            ]
        );
        assert!(store.get("nope").unwrap().is_none());
    }

    #[test]
    fn a_transition_happens_only_from_the_expected_state_and_is_announced() {
        let dir = tempfile::tempdir().unwrap();
        let store = JobStore::open(&dir.path().join("jobs.db")).unwrap();
        let job = store.create(&cell("cell-1"), TraceMode::Acute).unwrap();
        let mut events = store.subscribe();
        let cancelled = Some("cancelled before it started");
        assert!(
            store
                .transition(&job.id, JobState::Queued, JobState::Cancelled, cancelled)
                .unwrap()
        );
        // The dispatcher lost the race: the job must not start.
        assert!(
            !store
                .transition(&job.id, JobState::Queued, JobState::Running, None)
                .unwrap()
        );
        assert_eq!(
            store.get(&job.id).unwrap().unwrap().state,
            JobState::Cancelled
        );
        assert_eq!(
            events.try_recv().unwrap(),
            JobEvent::State {
                job_id: job.id.clone(),
                state: JobState::Cancelled,
                error: cancelled.map(str::to_string),
            }
        );
        assert!(
            events.try_recv().is_err(),
            "a failed transition was announced"
        );
    }

    #[test]
    fn a_job_is_shown_as_before_and_a_stored_value_that_does_not_parse_names_its_row_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jobs.db");
        let store = JobStore::open(&path).unwrap();
        let job = store.create(&cell("cell-1"), TraceMode::Obtuse).unwrap();
        let shown = serde_json::to_value(&job).unwrap();
        assert_eq!(
            (
                &shown["cell"],
                &shown["mode"],
                &shown["kind"],
                &shown["state"]
            ),
            (
                &serde_json::json!("cell-1"),
                &serde_json::json!("obtuse"),
                &serde_json::json!("cell"),
                &serde_json::json!("queued")
            )
        );
        Connection::open(&path)
            .unwrap()
            .execute_batch(
                "INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms) VALUES ('odd', 'cell-1', 'sideways', 'queued', 1, 1)",
            )
            .unwrap();
        let e = store.get("odd").unwrap_err().to_string();
        assert!(
            e.contains("\"odd\"") && e.contains("column mode") && e.contains("sideways"),
            "{e}"
        );
        let e = store.list().unwrap_err().to_string();
        assert!(e.contains("column mode"), "{e}");
        Connection::open(&path)
            .unwrap()
            .execute_batch("UPDATE jobs SET mode = 'acute', cell = 'cell/1' WHERE id = 'odd'")
            .unwrap();
        let e = store.get("odd").unwrap_err().to_string();
        assert!(e.contains("column cell") && e.contains("cell/1"), "{e}");
        assert_eq!(store.get(&job.id).unwrap().unwrap(), job);
    }
}
