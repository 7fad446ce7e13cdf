//! One row of the evaluation table, and the table as Markdown.

use serde::Serialize;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Row {
    /// The experiment, with the paper's section or figure.
    pub experiment: String,
    /// The paper's figure for it.
    pub paper: String,
    /// What edgetrace measured.
    pub ours: String,
    /// What edgetrace must reach.
    pub target: String,
    pub pass: bool,
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[Row]) -> String {
    let mut out =
        String::from("| experiment | paper | ours | target | pass |\n|---|---|---|---|---|\n");
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            r.experiment,
            r.paper,
            r.ours,
            r.target,
            if r.pass { "yes" } else { "**no**" }
        ));
    }
    let passed = rows.iter().filter(|r| r.pass).count();
    out.push_str(&format!("\n{passed} of {} rows pass\n", rows.len()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_marks_failures() {
        let row = |pass| Row {
            experiment: "e".into(),
            paper: "p".into(),
            ours: "o".into(),
            target: "t".into(),
            pass,
        };
        let table = markdown(&[row(true), row(false)]);
        assert!(table.contains("| e | p | o | t | yes |"));
        assert!(table.contains("| e | p | o | t | **no** |"));
        assert!(table.ends_with("1 of 2 rows pass\n"));
    }
}
