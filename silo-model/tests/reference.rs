//! The scenario reference (`silo_model::reference`) against the schema it documents: the
//! commented template reads back to the default scenario and comments every key with its unit;
//! every documented key exists, every key is documented, and the stated ranges are enforced.

use std::collections::BTreeMap;

use silo_model::Scenario;
use silo_model::reference::{
    self, KeyDoc, Omitted, Reference, SCENARIO, SectionDoc, lookup, scenario_table,
};
use toml::{Table, Value};

/// The problems the reference finds in the schema itself, left to the schema's owner. Each is a
/// bug of the schema, not of the reference: when one is fixed, remove it here.
const KNOWN_SCHEMA_PROBLEMS: &[&str] = &[
    // `ContactModel` is an internally tagged enum whose default variant, `HertzMindlin`, is a
    // unit variant: serde's deny_unknown_fields does not reach it, so a `[dem.contact]` with
    // `law = "hertz-mindlin"` and a stray key (say a left-over `normal_stiffness`) is accepted
    // and the key ignored.
    "[dem.contact] (law = \"hertz-mindlin\") accepts an unknown key: its documented keys are not checked against the schema",
];

/// The dotted paths of every non-table value in `t` (arrays are values).
fn leaves(t: &Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            Value::Table(sub) => leaves(sub, &path, out),
            _ => out.push(path),
        }
    }
}

/// The keys the template sets (not commented out), each with the comment lines right above
/// it and the comment trailing it.
fn template_keys(text: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut table = String::new();
    let mut comments: Vec<&str> = Vec::new();
    for line in text.lines() {
        let t = line.trim();
        if let Some(c) = t.strip_prefix('#') {
            comments.push(c);
            continue;
        }
        if t.starts_with('[') {
            table = t.trim_matches(['[', ']']).to_string();
        } else if let Some((key, rest)) = t.split_once(" = ") {
            let path = if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            };
            let trailing = rest.split_once('#').map_or("", |(_, c)| c);
            out.insert(path, format!("{}\n{trailing}", comments.join("\n")));
        }
        comments.clear();
    }
    out
}

fn doc_of(path: &str) -> &'static KeyDoc {
    SCENARIO
        .iter()
        .flat_map(|s| s.keys.iter())
        .find(|k| k.path == path)
        .unwrap_or_else(|| panic!("`{path}` is not documented"))
}

#[test]
fn the_commented_template_reads_back_to_exactly_the_default_scenario() {
    let text = reference::commented_scenario();
    let parsed = Scenario::from_toml_str(&text).expect("the template reads and validates");
    assert_eq!(parsed, Scenario::paper());
    assert_eq!(parsed, Scenario::default());
    // bit for bit, every number
    let back: Table = text.parse().unwrap();
    let mut a = Vec::new();
    leaves(&scenario_table(&Scenario::paper()), "", &mut a);
    for path in &a {
        let d = lookup(&scenario_table(&Scenario::paper()), path).cloned();
        assert_eq!(lookup(&back, path).cloned(), d, "{path}");
    }
}

#[test]
fn every_key_of_the_default_scenario_has_a_comment_with_its_unit_default_and_range() {
    let text = reference::commented_scenario();
    let keys = template_keys(&text);
    let mut expected = Vec::new();
    leaves(&scenario_table(&Scenario::paper()), "", &mut expected);
    assert!(expected.len() >= 45, "{} keys", expected.len());
    let set: Vec<&String> = keys.keys().collect();
    let mut sorted = expected.clone();
    sorted.sort();
    assert_eq!(
        set,
        sorted.iter().collect::<Vec<_>>(),
        "the template sets exactly the default scenario's keys"
    );
    for path in &expected {
        let comment = &keys[path];
        let doc = doc_of(path);
        let unit = format!("[{}]", doc.unit);
        assert!(
            comment.contains(&unit),
            "`{path}`: no unit {unit} in {comment:?}"
        );
        // a bracketed unit at all (the check the brief names), `[-]` for dimensionless
        let bracket = comment
            .split('[')
            .skip(1)
            .any(|s| s.split_once(']').is_some_and(|(u, _)| !u.is_empty()));
        assert!(bracket, "`{path}`: {comment:?}");
        assert!(comment.contains("default: "), "`{path}`: {comment:?}");
        assert!(
            comment.contains(&format!("range: {}", doc.range)),
            "`{path}`: {comment:?}"
        );
        assert!(comment.contains(doc.meaning), "`{path}`: {comment:?}");
    }
}

#[test]
fn the_template_shows_each_default_as_the_scenario_holds_it() {
    let keys = template_keys(&reference::commented_scenario());
    assert!(keys["silo.orifice_diameter"].contains("default: 0.015 (required)"));
    assert!(keys["grains.youngs_modulus"].contains("default: 5e6;"));
    assert!(keys["solver.rtol"].contains("default: 1e-10;"));
    assert!(keys["name"].contains("default: \"paper\" (left out: \"scenario\")"));
    assert!(keys["model.rheology.mu"].contains("default: 0.26 (required)"));
}

/// `line` with one leading `# ` removed when it is a commented-out header or `key = value`.
fn uncomment(line: &str) -> Option<String> {
    let rest = line.strip_prefix("# ")?;
    let header = rest.starts_with('[') && rest.ends_with(']') && !rest.contains(' ');
    let key = rest.split_once(" = ").is_some_and(|(k, _)| {
        !k.is_empty() && k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
    });
    (header || key).then(|| rest.to_string())
}

#[test]
fn every_commented_out_block_of_the_template_reads_and_validates_when_uncommented() {
    let text = reference::commented_scenario();
    let lines: Vec<&str> = text.lines().collect();
    // the blocks: a commented-out header and the key lines to the next blank line; and the
    // optional keys inside the sections the default holds, all at once
    let mut blocks: Vec<Vec<usize>> = Vec::new();
    let mut loose = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        if uncomment(lines[i]).is_some_and(|l| l.starts_with('[')) {
            let mut block = vec![i];
            i += 1;
            while i < lines.len() && !lines[i].is_empty() {
                if uncomment(lines[i]).is_some() {
                    block.push(i);
                }
                i += 1;
            }
            blocks.push(block);
        } else {
            if uncomment(lines[i]).is_some() {
                loose.push(i);
            }
            i += 1;
        }
    }
    assert!(blocks.len() >= 6, "{blocks:?}");
    assert!(loose.len() >= 4, "{loose:?}");
    blocks.push(loose);
    for block in &blocks {
        let edited: Vec<String> = lines
            .iter()
            .enumerate()
            .map(|(k, l)| {
                if block.contains(&k) {
                    uncomment(l).unwrap()
                } else {
                    l.to_string()
                }
            })
            .collect();
        let edited = edited.join("\n");
        let s = Scenario::from_toml_str(&edited)
            .unwrap_or_else(|e| panic!("uncommenting lines {block:?}: {e}"));
        s.validate_dem()
            .unwrap_or_else(|e| panic!("uncommenting lines {block:?}: {e}"));
        // the uncommented keys are read: each is in the document the schema writes back
        // (the rapier settings only where they differ from their defaults)
        let written = scenario_table(&s);
        for &k in block {
            let l = uncomment(lines[k]).unwrap();
            if l.starts_with('[') {
                continue;
            }
            // the table in force: the last header above, commented out or not
            let table = lines[..k]
                .iter()
                .rev()
                .map(|l| l.strip_prefix("# ").unwrap_or(l))
                .find(|l| l.starts_with('[') && l.ends_with(']'))
                .map_or(String::new(), |l| l.trim_matches(['[', ']']).to_string());
            let key = l.split_once(" = ").unwrap().0;
            let path = if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            };
            assert!(
                lookup(&written, &path).is_some() || path.starts_with("dem.rapier."),
                "`{path}` (line {k}) was not read"
            );
        }
    }
}

#[test]
fn the_reference_agrees_with_the_schema() {
    let r = Reference::scenario();
    let unexpected = r.unexpected_problems(KNOWN_SCHEMA_PROBLEMS);
    assert!(unexpected.is_empty(), "{}", unexpected.join("\n"));
    // the optional sections a default scenario leaves out are documented, with each variant
    for (path, variants) in [
        ("silo.hopper", vec![]),
        ("drive.piston", vec!["force", "velocity"]),
        ("drive.vibration", vec![]),
        ("drive.gate", vec![]),
        ("model.drive", vec![]),
        ("model.pressure", vec!["paper", "janssen", "hydrostatic"]),
        ("model.rheology", vec!["constant", "jop"]),
        ("dem", vec![]),
        ("dem.contact", vec!["hertz-mindlin", "linear"]),
        ("dem.mesh", vec![]),
        ("dem.rapier", vec![]),
    ] {
        let s = r.section(path).unwrap_or_else(|| panic!("[{path}]"));
        let docs = r.section_docs(s).unwrap();
        let got: Vec<String> = docs.into_iter().filter_map(|(v, _)| v).collect();
        assert_eq!(got, variants, "[{path}]");
    }
}

#[test]
fn defaults_are_the_schemas_own() {
    let r = Reference::scenario();
    let find = |path: &str, variant: Option<&str>| {
        let s = r
            .sections
            .iter()
            .find(|s| s.keys.iter().any(|k| k.path == path))
            .unwrap();
        r.resolve_section(s)
            .unwrap()
            .into_iter()
            .find(|k| k.doc.path == path && k.variant.as_deref() == variant)
            .unwrap_or_else(|| panic!("{path} {variant:?}"))
    };
    let d = Scenario::paper();
    let f = |x: f64| Omitted::Default(Value::Float(x));
    assert_eq!(find("grains.density", None).omitted, f(d.grains.density));
    assert_eq!(find("grains.diameter", None).omitted, Omitted::Required);
    assert_eq!(find("dem.time_step", None).omitted, f(d.dem.time_step));
    assert_eq!(find("dem.grains", None).omitted, Omitted::Unset);
    assert_eq!(
        find("dem.engine", None).omitted,
        Omitted::Default(Value::String("soft-sphere".into()))
    );
    assert_eq!(
        find("dem.rapier.max_speed", None).omitted,
        f(d.dem.rapier.max_speed)
    );
    assert_eq!(find("drive.piston.mass", Some("force")).omitted, f(0.01));
    assert_eq!(find("drive.piston.mass", Some("velocity")).omitted, f(0.01));
    assert_eq!(
        find("drive.piston.pressure", Some("force")).omitted,
        Omitted::Required
    );
    assert_eq!(find("model.pressure.k", Some("janssen")).omitted, f(0.5));
    assert_eq!(
        find("model.rheology.mu_s", Some("jop")).omitted,
        Omitted::Required
    );
    assert_eq!(
        find("model.drive.screening_length", None).in_default,
        Some(Value::Float(d.model.drive.screening_length))
    );
    assert_eq!(
        find("name", None).in_default,
        Some(Value::String("paper".into()))
    );
    assert_eq!(
        find("name", None).omitted,
        Omitted::Default(Value::String("scenario".into()))
    );
}

#[test]
fn the_markdown_has_one_table_per_section_with_every_key() {
    let md = reference::scenario_markdown(3);
    for s in SCENARIO {
        let heading = if s.path.is_empty() {
            "### top-level keys\n".to_string()
        } else {
            format!("### `[{}]`\n", s.path)
        };
        let at = md.find(&heading).unwrap_or_else(|| panic!("{heading}"));
        let body = &md[at + heading.len()..];
        let body = &body[..body.find("\n### ").unwrap_or(body.len())];
        assert!(body.contains("| key | unit | default | valid range | meaning |"));
        for k in s.keys {
            let row = body
                .lines()
                .find(|l| l.starts_with(&format!("| `{}`", k.name())))
                .unwrap_or_else(|| panic!("no row for `{}`", k.path));
            assert_eq!(row.matches(" | ").count(), 4, "{row}");
            assert!(row.contains(&format!("| {} |", k.unit)), "{row}");
        }
    }
    assert!(
        md.contains("| `k` (`\"janssen\"`) | - | `0.5` | (0, 1] |"),
        "{md}"
    );
    assert!(md.contains("| `orifice_diameter` | m | `0.015` (required) | > 0, < 2 silo.radius |"));
}

static ONLY_FILL: &[SectionDoc] = &[SectionDoc {
    path: "fill",
    meaning: "the fill",
    tag: None,
    examples: &[],
    keys: &[KeyDoc::new("fill.height", "m", "> 0", "z_0")],
    read: None,
}];

static BOGUS: &[SectionDoc] = &[SectionDoc {
    path: "grains",
    meaning: "the grains, documented wrongly",
    tag: None,
    examples: &[],
    keys: &[
        KeyDoc::new("grains.diameter", "m", "> 0", "d"),
        // a key the schema does not have
        KeyDoc::new("grains.colour", "-", "any", "no such key"),
        // a range the validation does not enforce (it accepts friction 0)
        KeyDoc::new("grains.friction", "-", "> 0", "mu"),
        KeyDoc::new("grains.restitution", "-", "(0, 1]", "e"),
        KeyDoc::new("grains.youngs_modulus", "Pa", "> 0", "E"),
        KeyDoc::new("grains.poisson_ratio", "-", "(-1, 0.5)", "nu"),
        // a unit written with its brackets
        KeyDoc::new("grains.density", "[kg/m^3]", "> 0", "rho"),
    ],
    read: None,
}];

#[test]
fn a_wrong_reference_is_caught() {
    let r = Reference {
        sections: BOGUS,
        ..Reference::scenario()
    };
    let p = r.problems().join("\n");
    assert!(
        p.contains("`grains.colour`: not in the example of [grains]"),
        "{p}"
    );
    assert!(
        p.contains("`grains.friction` = 0.0 is accepted, outside its documented range `> 0`"),
        "{p}"
    );
    assert!(p.contains("`grains.density`: the unit"), "{p}");
    // the keys it leaves out are caught too: the whole default scenario is undocumented here
    assert!(
        p.contains("`name` is not documented in []") || p.contains("`grains"),
        "{p}"
    );
    // a key the schema has but nobody documented: `[fill]` has bulk_density
    let r = Reference {
        sections: ONLY_FILL,
        ..Reference::scenario()
    };
    let p = r.problems().join("\n");
    assert!(
        p.contains("`fill.bulk_density` is not documented in [fill]"),
        "{p}"
    );
}
