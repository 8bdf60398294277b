//! `silo scenario --commented` and `--reference-markdown` end to end: the template reads back to
//! the default scenario with every key commented with its unit, and `docs/guide/scenario.md` is
//! exactly what the code generates.
//!
//! To regenerate the Markdown after changing a key, its doc or a default:
//! `cargo run -- scenario --reference-markdown > docs/guide/scenario.md`, or
//! `SILO_BLESS=1 cargo test --test scenario_reference`.

use std::path::Path;
use std::process::Command;

use silo::control_job::DEFAULT_CONTROL_SCENARIO;
use silo::silo_control::reference::{CONTROL, control_reference};
use silo::silo_model::Scenario;
use silo::silo_model::reference::{Reference, SCENARIO};

const GUIDE: &str = "docs/guide/scenario.md";

fn silo(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_silo"))
        .args(args)
        .output()
        .expect("silo runs");
    assert!(
        out.status.success(),
        "silo {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("UTF-8")
}

/// The dotted paths of every non-table value of a TOML table.
fn leaves(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => leaves(sub, &path, out),
            _ => out.push(path),
        }
    }
}

#[test]
fn the_commented_scenario_reads_back_to_the_default_and_comments_every_key_with_a_unit() {
    let text = silo(&["scenario", "--commented"]);
    assert_eq!(
        Scenario::from_toml_str(&text).expect("reads and validates"),
        Scenario::paper()
    );
    // plain `silo scenario` prints the same commented template; `--bare` the bare TOML
    assert_eq!(silo(&["scenario"]), text);
    assert_eq!(
        silo(&["scenario", "--bare"]),
        Scenario::paper().to_toml_string()
    );
    // every key set has comment lines right above it, holding a bracketed unit ([-] included)
    let mut table = String::new();
    let mut comment: Vec<&str> = Vec::new();
    let mut commented = Vec::new();
    for line in text.lines() {
        if let Some(c) = line.strip_prefix('#') {
            comment.push(c);
            continue;
        }
        if line.starts_with('[') {
            table = line.trim_matches(['[', ']']).to_string();
        } else if let Some((key, _)) = line.split_once(" = ") {
            let path = if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            };
            let unit = comment.iter().any(|c| {
                c.split('[')
                    .skip(1)
                    .any(|r| r.split_once(']').is_some_and(|(u, _)| !u.trim().is_empty()))
            });
            assert!(unit, "`{path}` has no [unit] in its comment {comment:?}");
            commented.push(path);
        }
        comment.clear();
    }
    let mut expected = Vec::new();
    leaves(
        &toml::Table::try_from(Scenario::paper()).unwrap(),
        "",
        &mut expected,
    );
    commented.sort();
    expected.sort();
    assert_eq!(commented, expected);
}

#[test]
fn the_markdown_reference_is_what_the_code_generates() {
    let generated = silo(&["scenario", "--reference-markdown"]);
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(GUIDE);
    if std::env::var_os("SILO_BLESS").is_some() {
        std::fs::write(&path, &generated).expect("writes docs/guide/scenario.md");
    }
    let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
    if on_disk != generated {
        let line = on_disk
            .lines()
            .zip(generated.lines())
            .position(|(a, b)| a != b)
            .map_or_else(
                || on_disk.lines().count().min(generated.lines().count()) + 1,
                |i| i + 1,
            );
        panic!(
            "{GUIDE} differs from what the code generates (first at line {line}); regenerate it \
             with `cargo run -- scenario --reference-markdown > {GUIDE}` or \
             `SILO_BLESS=1 cargo test --test scenario_reference`"
        );
    }
    // one table per section, the optional ones and every variant included
    for heading in [
        "### `[silo]`",
        "### `[silo.hopper]`",
        "### `[drive.piston]`",
        "### `[drive.vibration]`",
        "### `[drive.gate]`",
        "### `[model.drive]`",
        "### `[model.pressure]`",
        "### `[model.rheology]`",
        "### `[dem]`",
        "### `[dem.contact]`",
        "### `[dem.mesh]`",
        "### `[dem.rapier]`",
        "### `[control]`",
        "### `[control.actuators.gate]`",
        "### `[control.mpc]`",
        "### `[control.mpc.move_blocking]`",
        "### `[control.pid.gains]`",
        "### `[control.sensor]`",
        "### `[control.estimator]`",
    ] {
        assert!(generated.contains(&format!("\n{heading}\n")), "{heading}");
    }
    for row in [
        "| `k` (`\"janssen\"`) |",
        "| `wall_friction` (`\"janssen\"`) |",
        "| `mu_s` (`\"jop\"`) |",
        "| `normal_stiffness` (`\"linear\"`) |",
        "| `speed` (`\"velocity\"`) |",
    ] {
        assert!(generated.contains(row), "{row}");
    }
}

/// The keys of `t` as the reference sees them: tables that are (or hold) documented sections
/// are walked into, any other value (a free table such as `plant_model` included) is a key.
fn keys_of(t: &toml::Table, prefix: &str, reference: &Reference, out: &mut Vec<String>) {
    for (k, v) in t {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) if reference.holds_sections(&path) => {
                keys_of(sub, &path, reference, out)
            }
            _ => out.push(path),
        }
    }
}

#[test]
fn every_key_of_the_built_in_control_scenario_is_documented() {
    let doc: toml::Table = DEFAULT_CONTROL_SCENARIO.parse().unwrap();
    let (model, control) = (Reference::scenario(), control_reference());
    let mut keys = Vec::new();
    let mut scenario = doc.clone();
    let section = scenario.remove("control").expect("a [control] section");
    keys_of(&scenario, "", &model, &mut keys);
    let scenario_keys = keys.len();
    let mut table = toml::Table::new();
    table.insert("control".into(), section);
    keys_of(&table, "", &control, &mut keys);
    assert!(keys.len() > scenario_keys + 15, "{keys:?}");
    for (i, path) in keys.iter().enumerate() {
        let docs = if i < scenario_keys { SCENARIO } else { CONTROL };
        assert!(
            docs.iter()
                .flat_map(|s| s.keys.iter())
                .any(|k| k.path == path),
            "`{path}` of the built-in control scenario is not documented"
        );
    }
}
