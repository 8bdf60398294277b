//! The repository as a newcomer meets it: it carries everything it reads (no file names a path
//! outside it), it speaks of results by commit and command (no file names a numbered work period
//! or a scratch script), every relative link of its Markdown resolves, and the README stays a
//! guide of at most 12 kB.

use std::path::{Path, PathBuf};

use regex::Regex;

/// The repository's root.
fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Every text file of the repository (UTF-8, below 4 MB), outside build output and git.
fn text_files() -> Vec<(PathBuf, String)> {
    fn walk(dir: &Path, out: &mut Vec<(PathBuf, String)>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for path in entries {
            let name = path.file_name().unwrap().to_string_lossy().to_string();
            if path.is_dir() {
                if !matches!(name.as_str(), "target" | ".git" | "silo-out") {
                    walk(&path, out);
                }
            } else if std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) < 4 << 20
                && let Ok(text) = std::fs::read_to_string(&path)
            {
                out.push((path, text));
            }
        }
    }
    let mut out = Vec::new();
    walk(root(), &mut out);
    out
}

/// Each line of a file that matches `pattern`, as `path:line: text`.
fn offending(pattern: &Regex) -> Vec<String> {
    let mut found = Vec::new();
    for (path, text) in text_files() {
        for (k, line) in text.lines().enumerate() {
            if pattern.is_match(line) {
                let shown = path.strip_prefix(root()).unwrap_or(&path).display();
                found.push(format!("{shown}:{}: {}", k + 1, line.trim()));
            }
        }
    }
    found
}

#[test]
fn no_file_names_a_path_outside_the_repository_or_a_scratch_folder() {
    // written in pieces, so that this file does not match itself
    let outside = Regex::new(&format!(r"\.\./{}|/{}/", "shared", "tmp")).unwrap();
    let found = offending(&outside);
    assert!(
        found.is_empty(),
        "files name paths outside the repository:\n{}",
        found.join("\n")
    );
}

#[test]
fn no_file_speaks_of_numbered_work_periods() {
    let period = Regex::new(&format!(
        r"(?i)\b({}s?|{}s?|work periods?) \d",
        "session", "stop"
    ))
    .unwrap();
    let found = offending(&period);
    assert!(
        found.is_empty(),
        "files speak of numbered work periods (name the commit and the command instead):\n{}",
        found.join("\n")
    );
}

/// The Markdown files a reader follows links through.
fn markdown() -> Vec<(PathBuf, String)> {
    text_files()
        .into_iter()
        .filter(|(p, _)| p.extension().is_some_and(|e| e == "md"))
        .collect()
}

#[test]
fn every_relative_link_in_the_markdown_resolves() {
    let link = Regex::new(r#"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)"#).unwrap();
    let files = markdown();
    assert!(
        files.iter().any(|(p, _)| p.ends_with("README.md")),
        "README.md is missing"
    );
    let mut broken = Vec::new();
    let mut checked = 0;
    for (path, text) in &files {
        let dir = path.parent().unwrap();
        for cap in link.captures_iter(text) {
            let target = &cap[1];
            if target.starts_with('#') || target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let file = target.split('#').next().unwrap();
            let resolved = dir.join(file);
            checked += 1;
            let inside = resolved
                .canonicalize()
                .map(|r| r.starts_with(root().canonicalize().unwrap()));
            if !matches!(inside, Ok(true)) {
                let shown = path.strip_prefix(root()).unwrap_or(path).display();
                broken.push(format!("{shown}: ({target})"));
            }
        }
    }
    assert!(
        broken.is_empty(),
        "links that do not resolve inside the repository:\n{}",
        broken.join("\n")
    );
    assert!(
        checked >= 10,
        "only {checked} relative links found: is the docs/ book there?"
    );
}

#[test]
fn the_readme_is_a_guide_of_at_most_12_kb_with_the_two_set_up_commands() {
    let readme = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    assert!(
        readme.len() <= 12 * 1024,
        "README.md is {} bytes: move the rest into docs/",
        readme.len()
    );
    for command in ["cargo run --release", "cargo test --workspace"] {
        assert!(
            readme.contains(&format!("\n{command}\n")),
            "the README lacks the set-up command `{command}` on a line of its own"
        );
    }
    // the test command is the one CI runs
    let ci = std::fs::read_to_string(root().join(".ci/run")).expect(".ci/run");
    assert!(
        ci.lines().any(|l| l.trim() == "cargo test --workspace"),
        ".ci/run does not run the README's test command"
    );
}

#[test]
fn the_licenses_the_manifest_names_are_shipped() {
    let manifest = std::fs::read_to_string(root().join("Cargo.toml")).unwrap();
    assert!(manifest.contains(r#"license = "MIT OR Apache-2.0""#));
    let mit = std::fs::read_to_string(root().join("LICENSE-MIT")).expect("LICENSE-MIT");
    assert!(mit.contains("Permission is hereby granted, free of charge"));
    let apache = std::fs::read_to_string(root().join("LICENSE-APACHE")).expect("LICENSE-APACHE");
    assert!(apache.contains("Apache License") && apache.contains("Version 2.0"));
}

#[test]
fn the_tour_scenarios_load_and_set_up_a_dem_run() {
    let dir = root().join("scenarios");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("scenarios/") {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let s = silo::silo_model::Scenario::from_file(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let particles = s.dem.particle_file.clone().expect("the reference packing");
            assert!(particles.is_file(), "{}", particles.display());
            silo::silo_dem::Simulation::new(s, 1)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            names.push(path.file_stem().unwrap().to_string_lossy().to_string());
        }
    }
    names.sort();
    assert_eq!(names, ["gated", "silo-mini", "surcharged", "vibrated"]);
    // the README's tour runs each of them
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    for name in &names {
        assert!(readme.contains(&format!("scenarios/{name}.toml")), "{name}");
    }
}
