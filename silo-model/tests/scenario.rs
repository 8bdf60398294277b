//! Scenario parsing and validation: every bad input is refused with an error that names the field
//! and the value.

use silo_model::{ModelError, Scenario};

fn expect_invalid(text: &str, field: &str, value: &str) {
    match Scenario::from_toml_str(text) {
        Err(e @ ModelError::Invalid { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(&format!("`{field}`")), "{msg}");
            assert!(msg.contains(value), "{msg} should show {value}");
        }
        other => panic!("{field} = {value}: expected Invalid, got {other:?}"),
    }
}

fn paper_toml() -> String {
    Scenario::paper().to_toml_string()
}

/// Replaces `key = ...` inside `[section]` (or at the top when section is empty).
fn with(section: &str, key: &str, value: &str) -> String {
    let text = paper_toml();
    let mut out = Vec::new();
    let mut current = String::new();
    let mut done = false;
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            current = t.trim_matches(|c| c == '[' || c == ']').to_string();
        }
        if !done && current == section && t.starts_with(&format!("{key} =")) {
            out.push(format!("{key} = {value}"));
            done = true;
        } else {
            out.push(line.to_string());
        }
    }
    assert!(done, "{section}.{key} not found in\n{text}");
    out.join("\n")
}

#[test]
fn the_paper_scenario_round_trips_through_toml() {
    let s = Scenario::from_toml_str(&paper_toml()).unwrap();
    assert_eq!(s, Scenario::paper());
}

#[test]
fn a_minimal_scenario_takes_the_documented_defaults() {
    let s = Scenario::from_toml_str(
        r#"
        [silo]
        radius = 0.015
        orifice_diameter = 0.015
        [grains]
        diameter = 0.001
        [fill]
        height = 0.1
        bulk_density = 1160.0
        "#,
    )
    .unwrap();
    assert_eq!(s.model, silo_model::ModelParams::default());
    assert_eq!(s.gravity, 9.81);
    assert_eq!(s.grains.density, 2000.0);
}

#[test]
fn negative_zero_and_nan_sizes_are_refused() {
    let fields = [
        ("silo", "radius"),
        ("silo", "orifice_diameter"),
        ("grains", "diameter"),
        ("grains", "density"),
        ("fill", "height"),
        ("fill", "bulk_density"),
        ("", "gravity"),
    ];
    for (section, key) in fields {
        let name = if section.is_empty() {
            key.to_string()
        } else {
            format!("{section}.{key}")
        };
        expect_invalid(&with(section, key, "-0.01"), &name, "-0.01");
        expect_invalid(&with(section, key, "0.0"), &name, "= 0");
        expect_invalid(&with(section, key, "nan"), &name, "NaN");
        expect_invalid(&with(section, key, "inf"), &name, "inf");
    }
}

#[test]
fn an_orifice_not_narrower_than_the_silo_is_refused() {
    expect_invalid(
        &with("silo", "orifice_diameter", "0.03"),
        "silo.orifice_diameter",
        "0.03",
    );
    expect_invalid(
        &with("silo", "orifice_diameter", "0.05"),
        "silo.orifice_diameter",
        "0.05",
    );
    // just narrower is fine (grain and k adjusted to keep D_o - k d > 0)
    assert!(Scenario::from_toml_str(&with("silo", "orifice_diameter", "0.0299")).is_ok());
}

#[test]
fn a_grain_not_smaller_than_the_orifice_is_refused() {
    expect_invalid(
        &with("grains", "diameter", "0.015"),
        "grains.diameter",
        "0.015",
    );
    expect_invalid(
        &with("grains", "diameter", "0.02"),
        "grains.diameter",
        "0.02",
    );
}

#[test]
fn out_of_range_model_parameters_are_refused() {
    expect_invalid(&with("model", "alpha", "-1.0"), "model.alpha", "-1");
    expect_invalid(
        &with("model", "orifice_density_ratio", "1.5"),
        "model.orifice_density_ratio",
        "1.5",
    );
    // k so large that the effective orifice D_o - k d vanishes
    expect_invalid(
        &with("model", "beverloo_k", "15.0"),
        "model.beverloo_k",
        "15",
    );
    expect_invalid(
        &with("grains", "restitution", "1.2"),
        "grains.restitution",
        "1.2",
    );
    expect_invalid(
        &with("fill", "bulk_density", "2500.0"),
        "fill.bulk_density",
        "2500",
    );
    expect_invalid(
        &with("solver", "output_interval", "1000.0"),
        "solver.output_interval",
        "1000",
    );
    expect_invalid(
        &with("model.rheology", "mu", "-0.2"),
        "model.rheology.mu",
        "-0.2",
    );
    expect_invalid(
        &with("model.pressure", "mu", "0.0"),
        "model.pressure.mu",
        "0",
    );
    // the surcharge's start-up: a share of the screening (0 to 1) over a positive time
    expect_invalid(
        &with("model.drive", "surcharge_startup", "1.5"),
        "model.drive.surcharge_startup",
        "1.5",
    );
    expect_invalid(
        &with("model.drive", "surcharge_startup", "-0.1"),
        "model.drive.surcharge_startup",
        "-0.1",
    );
    expect_invalid(
        &with("model.drive", "surcharge_startup_time", "0.0"),
        "model.drive.surcharge_startup_time",
        "0",
    );
    expect_invalid(
        &with("model.drive", "surcharge_startup_time", "nan"),
        "model.drive.surcharge_startup_time",
        "NaN",
    );
}

#[test]
fn unknown_fields_are_refused_by_name() {
    for (text, name) in [
        (paper_toml().replace("radius =", "radus ="), "radus"),
        (format!("colour = \"red\"\n{}", paper_toml()), "colour"),
        (
            paper_toml().replace("[model.rheology]", "[model.rheology]\nmu_s = 0.3"),
            "mu_s",
        ),
    ] {
        match Scenario::from_toml_str(&text) {
            Err(e @ ModelError::Parse(_)) => {
                let msg = e.to_string();
                assert!(msg.contains(&format!("unknown field `{name}`")), "{msg}");
            }
            other => panic!("expected a parse error for {name}, got {other:?}"),
        }
    }
}

#[test]
fn malformed_toml_and_missing_files_are_errors_not_panics() {
    assert!(matches!(
        Scenario::from_toml_str("[silo\nradius = "),
        Err(ModelError::Parse(_))
    ));
    assert!(matches!(
        Scenario::from_toml_str("[silo]\nradius = \"wide\""),
        Err(ModelError::Parse(_))
    ));
    let e = Scenario::from_file("/nonexistent/silo.toml").unwrap_err();
    assert!(e.to_string().contains("/nonexistent/silo.toml"));
}

#[test]
fn a_name_that_could_leave_the_output_folder_is_refused() {
    for bad in ["../../etc", "a/b", "", ".hidden", "sp ace"] {
        let text = paper_toml().replace("name = \"paper\"", &format!("name = {bad:?}"));
        let e = Scenario::from_toml_str(&text).unwrap_err().to_string();
        assert!(e.contains("invalid `name`"), "{bad}: {e}");
    }
    let ok = paper_toml().replace("name = \"paper\"", "name = \"run-2.b_c\"");
    assert!(Scenario::from_toml_str(&ok).is_ok());
}

#[test]
fn dem_fields_are_checked_and_a_relative_particle_file_follows_the_scenario() {
    // the [dem] section round-trips and its ranges are checked by name
    let s = Scenario::silo_mini();
    assert_eq!(Scenario::from_toml_str(&s.to_toml_string()).unwrap(), s);
    let text = s.to_toml_string();
    for (from, to, field) in [
        ("time_step = 0.00001", "time_step = -1e-5", "dem.time_step"),
        ("size_spread = 0.0", "size_spread = 0.6", "dem.size_spread"),
        (
            "removal_depth = 0.01",
            "removal_depth = 0.0",
            "dem.removal_depth",
        ),
    ] {
        assert!(text.contains(from), "{from}");
        match Scenario::from_toml_str(&text.replace(from, to)) {
            Err(ModelError::Invalid { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    // a hopper's angle is checked, and a DEM-only limit does not bind the model
    let mut h = Scenario::silo_mini();
    h.silo.hopper = Some(silo_model::Hopper {
        half_angle_deg: 95.0,
    });
    assert!(h.validate().is_err());
    let mut fine = Scenario::paper();
    fine.grains.diameter = 0.0004; // smaller than the default skin: the ODE does not care
    assert!(fine.validate().is_ok() && fine.validate_dem().is_err());
    // relative particle files are read from the scenario's folder
    let dir = std::env::temp_dir().join(format!("silo-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut s = Scenario::silo_mini();
    s.dem.particle_file = Some("grains.csv".into());
    let path = dir.join("s.toml");
    std::fs::write(&path, s.to_toml_string()).unwrap();
    let read = Scenario::from_file(&path).unwrap();
    assert_eq!(read.dem.particle_file.unwrap(), dir.join("grains.csv"));
    std::fs::remove_dir_all(&dir).unwrap();
}
