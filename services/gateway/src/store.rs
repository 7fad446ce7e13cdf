//! The job store: one SQLite file in WAL mode. Every state change is written before it is
//! acted on, so a gateway that stops at any moment loses no job; on the next start, jobs that
//! were running are marked failed with the reason and queued jobs run.

use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;
use std::path::Path;
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }

    fn parse(s: &str) -> rusqlite::Result<Self> {
        Ok(match s {
            "queued" => Self::Queued,
            "running" => Self::Running,
            "succeeded" => Self::Succeeded,
            "failed" => Self::Failed,
            "cancelled" => Self::Cancelled,
            other => {
                return Err(rusqlite::Error::InvalidColumnType(
                    3,
                    format!("job state {other:?}"),
                    rusqlite::types::Type::Text,
                ));
            }
        })
    }

    pub fn is_terminal(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }
}

/// A job as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct Job {
    pub id: String,
    pub cell: String,
    pub mode: String,
    pub state: JobState,
    /// Milliseconds since the Unix epoch.
    pub created_ms: i64,
    pub updated_ms: i64,
    /// The latest progress report from the cell.
    pub progress: Option<serde_json::Value>,
    /// The result, once the job ended (also for failed jobs that traced part of the edge).
    pub result: Option<serde_json::Value>,
    /// Why the job failed or was cancelled.
    pub error: Option<String>,
}

pub struct JobStore {
    connection: Mutex<Connection>,
}

fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

const COLUMNS: &str = "id, cell, mode, state, created_ms, updated_ms, progress, result, error";

fn row_to_job(row: &rusqlite::Row) -> rusqlite::Result<Job> {
    let json = |i: usize| -> rusqlite::Result<Option<serde_json::Value>> {
        let text: Option<String> = row.get(i)?;
        Ok(text.and_then(|t| serde_json::from_str(&t).ok()))
    };
    Ok(Job {
        id: row.get(0)?,
        cell: row.get(1)?,
        mode: row.get(2)?,
        state: JobState::parse(&row.get::<_, String>(3)?)?,
        created_ms: row.get(4)?,
        updated_ms: row.get(5)?,
        progress: json(6)?,
        result: json(7)?,
        error: row.get(8)?,
    })
}

impl JobStore {
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let connection = Connection::open(path)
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
            );
            CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs (state, created_ms);",
        )?;
        Ok(Self {
            connection: Mutex::new(connection),
        })
    }

    fn with<T>(&self, f: impl FnOnce(&Connection) -> rusqlite::Result<T>) -> anyhow::Result<T> {
        let connection = self
            .connection
            .lock()
            .map_err(|_| anyhow::anyhow!("job store lock poisoned"))?;
        Ok(f(&connection)?)
    }

    /// A new queued job.
    pub fn create(&self, cell: &str, mode: &str) -> anyhow::Result<Job> {
        let id = uuid::Uuid::new_v4().to_string();
        let now = now_ms();
        self.with(|c| {
            c.execute(
                "INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms) VALUES (?1, ?2, ?3, 'queued', ?4, ?4)",
                params![id, cell, mode, now],
            )
        })?;
        self.get(&id)?
            .ok_or_else(|| anyhow::anyhow!("job {id} vanished after insert"))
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
            let mut statement = c.prepare(&format!(
                "SELECT {COLUMNS} FROM jobs ORDER BY created_ms DESC, id"
            ))?;
            statement.query_map([], row_to_job)?.collect()
        })
    }

    /// Queued jobs, oldest first.
    pub fn queued(&self) -> anyhow::Result<Vec<Job>> {
        self.with(|c| {
            let mut statement = c.prepare(&format!(
                "SELECT {COLUMNS} FROM jobs WHERE state = 'queued' ORDER BY created_ms, id"
            ))?;
            statement.query_map([], row_to_job)?.collect()
        })
    }

    pub fn set_state(&self, id: &str, state: JobState, error: Option<&str>) -> anyhow::Result<()> {
        self.with(|c| {
            c.execute(
                "UPDATE jobs SET state = ?2, error = ?3, updated_ms = ?4 WHERE id = ?1",
                params![id, state.as_str(), error, now_ms()],
            )
        })?;
        Ok(())
    }

    pub fn set_progress(&self, id: &str, progress: &serde_json::Value) -> anyhow::Result<()> {
        self.with(|c| {
            c.execute(
                "UPDATE jobs SET progress = ?2, updated_ms = ?3 WHERE id = ?1",
                params![id, progress.to_string(), now_ms()],
            )
        })?;
        Ok(())
    }

    /// Ends a job with its result, in one write.
    pub fn finish(
        &self,
        id: &str,
        state: JobState,
        result: &serde_json::Value,
        error: Option<&str>,
    ) -> anyhow::Result<()> {
        self.with(|c| {
            c.execute(
                "UPDATE jobs SET state = ?2, result = ?3, error = ?4, updated_ms = ?5 WHERE id = ?1",
                params![id, state.as_str(), result.to_string(), error, now_ms()],
            )
        })?;
        Ok(())
    }

    /// Marks jobs left running by a previous gateway as failed, with the reason; returns how many.
    pub fn recover_after_restart(&self) -> anyhow::Result<usize> {
        self.with(|c| {
            c.execute(
                "UPDATE jobs SET state = 'failed', error = 'the gateway stopped while this job was running; the cell may have finished it unobserved', updated_ms = ?1 WHERE state = 'running'",
                [now_ms()],
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_survive_reopening_and_running_ones_are_failed_with_a_reason() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jobs.db");
        let (queued, running, done) = {
            let store = JobStore::open(&path).unwrap();
            let queued = store.create("cell-1", "acute").unwrap();
            let running = store.create("cell-1", "acute").unwrap();
            let done = store.create("cell-2", "acute").unwrap();
            store
                .set_state(&running.id, JobState::Running, None)
                .unwrap();
            store
                .finish(
                    &done.id,
                    JobState::Succeeded,
                    &serde_json::json!({"rms_mm": 1.0}),
                    None,
                )
                .unwrap();
            (queued, running, done)
        };
        let store = JobStore::open(&path).unwrap();
        assert_eq!(store.recover_after_restart().unwrap(), 1);
        assert_eq!(
            store.get(&queued.id).unwrap().unwrap().state,
            JobState::Queued
        );
        let failed = store.get(&running.id).unwrap().unwrap();
        assert_eq!(failed.state, JobState::Failed);
        assert!(failed.error.unwrap().contains("gateway stopped"));
        let done = store.get(&done.id).unwrap().unwrap();
        assert_eq!(done.state, JobState::Succeeded);
        assert_eq!(done.result.unwrap()["rms_mm"], 1.0);
        assert_eq!(store.list().unwrap().len(), 3);
        assert_eq!(store.queued().unwrap().len(), 1);
        assert!(store.get("nope").unwrap().is_none());
    }
}
