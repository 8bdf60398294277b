//! Output folders, CSV traces and `name = value` summaries.
//!
//! A job never overwrites what an earlier job wrote: it names a fresh folder (`base/name-001`,
//! `base/name-002`, ...), or refuses an explicit folder that already holds files.
//!
//! Also the report of an error that stops the command line ([`error_report`]).

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// Creates and returns the first free folder `base/name-NNN`.
pub fn fresh_dir(base: &Path, name: &str) -> Result<PathBuf> {
    fs::create_dir_all(base).with_context(|| format!("cannot create {}", base.display()))?;
    for n in 1..10_000 {
        let dir = base.join(format!("{name}-{n:03}"));
        match fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot create {}", dir.display())),
        }
    }
    bail!("no free output folder name under {}", base.display())
}

/// Creates `dir` if needed; refuses a folder that already holds files, so nothing is lost.
pub fn explicit_dir(dir: &Path) -> Result<PathBuf> {
    if dir.exists() {
        let mut entries =
            fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
        if entries.next().is_some() {
            bail!(
                "output folder {} already holds files; choose another (nothing was overwritten)",
                dir.display()
            );
        }
    } else {
        fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(dir.to_path_buf())
}

/// Picks the output folder of a job: `explicit` if given, else a fresh one under `silo-out/`.
pub fn job_dir(explicit: Option<&Path>, name: &str) -> Result<PathBuf> {
    match explicit {
        Some(dir) => explicit_dir(dir),
        None => fresh_dir(Path::new("silo-out"), name),
    }
}

/// Writes a CSV time series: `header` names each column with its unit, e.g. `t \[s\]`.
pub fn write_csv(path: &Path, header: &[&str], rows: &[Vec<f64>]) -> Result<()> {
    let mut w = csv::Writer::from_path(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    w.write_record(header)?;
    for row in rows {
        debug_assert_eq!(row.len(), header.len());
        w.write_record(row.iter().map(|x| format!("{x:.10e}")))?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// An ordered list of `name = value` lines: what examples print and summaries hold.
#[derive(Debug, Default, Clone)]
pub struct Summary {
    lines: Vec<(String, String)>,
}

impl Summary {
    /// Adds a number.
    pub fn num(&mut self, name: &str, value: f64) -> &mut Self {
        self.lines.push((name.to_string(), format!("{value:.6e}")));
        self
    }

    /// Adds text.
    pub fn text(&mut self, name: &str, value: impl std::fmt::Display) -> &mut Self {
        self.lines.push((name.to_string(), value.to_string()));
        self
    }

    /// The value of `name`, if present.
    pub fn get(&self, name: &str) -> Option<&str> {
        self.lines
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The lines, one `name = value` each.
    pub fn render(&self) -> String {
        let mut s = String::new();
        for (n, v) in &self.lines {
            let _ = writeln!(s, "{n} = {v}");
        }
        s
    }

    /// Writes the lines to `path`.
    pub fn write(&self, path: &Path) -> Result<()> {
        fs::write(path, self.render()).with_context(|| format!("cannot write {}", path.display()))
    }
}

/// The report of an error that stops a command: `Error: <message>`, then each cause in a
/// `Caused by:` list (numbered when there are several, as anyhow writes them), leaving out a
/// cause whose text the lines before it already hold. Many errors write their source into
/// their own message (`cannot read scenario file `x`: No such file or directory`, or
/// thiserror's `#[error("model: {0}")]` over a `#[from]` source), so anyhow's report printed it
/// twice.
pub fn error_report(error: &anyhow::Error) -> String {
    let mut said = error.to_string();
    let mut causes = Vec::new();
    for cause in error.chain().skip(1) {
        let text = cause.to_string();
        if said.contains(text.trim()) {
            continue;
        }
        said.push('\n');
        said.push_str(&text);
        causes.push(text);
    }
    let mut out = format!("Error: {}", error.to_string().trim_end());
    out.push('\n');
    if !causes.is_empty() {
        out.push_str("\nCaused by:\n");
        for (k, c) in causes.iter().enumerate() {
            let mut lines = c.trim_end().lines();
            let first = lines.next().unwrap_or("");
            if causes.len() == 1 {
                let _ = writeln!(out, "    {first}");
            } else {
                let _ = writeln!(out, "    {k}: {first}");
            }
            let indent = if causes.len() == 1 { 4 } else { 7 };
            for line in lines {
                let _ = writeln!(out, "{:indent$}{line}", "");
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::error_report;
    use anyhow::Context;

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(io).context("cannot read x.toml: no such file");
        assert_eq!(
            error_report(&e),
            "Error: cannot read x.toml: no such file\n"
        );
        // a cause with news is kept, numbered when there are several
        let e = Err::<(), _>(anyhow::anyhow!("disk full"))
            .context("cannot write a")
            .context("job b")
            .unwrap_err();
        assert_eq!(
            error_report(&e),
            "Error: job b\n\nCaused by:\n    0: cannot write a\n    1: disk full\n"
        );
    }
}
