//! What the command-line tests share: running the `silo` binary and reading its `name = value`
//! lines.

#![allow(dead_code)]

use std::path::Path;
use std::process::Command;

/// Runs `silo ARGS` in `cwd`: (success, stdout, stderr). Error reports come without
/// backtraces, whatever the caller's shell asks for.
pub fn silo(args: &[&str], cwd: &Path) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_silo"))
        .args(args)
        .current_dir(cwd)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .expect("silo runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The text of the line `name = ...` of `text`.
pub fn value<'a>(text: &'a str, name: &str) -> &'a str {
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} = ")))
        .unwrap_or_else(|| panic!("{name} missing in\n{text}"))
        .trim()
}

/// The number of the line `name = ...` of `text`.
pub fn number(text: &str, name: &str) -> f64 {
    let v = value(text, name);
    v.parse()
        .unwrap_or_else(|e| panic!("{name} = {v:?} is not a number: {e}"))
}
