//! CPU time of a process from /proc (user + system), for the benches that say what a process
//! costs: `bench shm` per frame, `bench cells` per service.

use anyhow::Context;

unsafe extern "C" {
    fn sysconf(name: i32) -> i64;
}

/// Linux's _SC_CLK_TCK.
const CLOCK_TICKS: i32 = 2;

/// User + system CPU time of process `pid` ("self" for this one), milliseconds.
pub fn process_cpu_ms(pid: &str) -> anyhow::Result<f64> {
    let path = format!("/proc/{pid}/stat");
    let stat = std::fs::read_to_string(&path).with_context(|| format!("reading {path}"))?;
    // The fields after the command name (which may hold spaces) in parentheses.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, rest)| rest)
        .with_context(|| format!("{path}: no command name"))?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    let ticks = |i: usize| -> anyhow::Result<f64> {
        Ok(fields
            .get(i)
            .with_context(|| format!("{path}: too few fields"))?
            .parse::<f64>()?)
    };
    // SAFETY: sysconf takes a constant and returns a number; it has no other effect.
    let per_second = unsafe { sysconf(CLOCK_TICKS) } as f64;
    Ok((ticks(11)? + ticks(12)?) * 1e3 / per_second)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_spent_cpu_time_and_a_missing_one_is_an_error() {
        let spin = std::time::Instant::now();
        while spin.elapsed() < std::time::Duration::from_millis(30) {
            std::hint::black_box(0u64);
        }
        assert!(process_cpu_ms("self").unwrap() > 0.0);
        let err = process_cpu_ms("999999999").unwrap_err();
        assert!(
            format!("{err:#}").contains("/proc/999999999/stat"),
            "{err:#}"
        );
    }
}
