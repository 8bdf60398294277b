//! `silo serve` and `silo control` end to end, as a user runs them: the service binds the port
//! it is given, names it, and answers a rig's configure, readings and status over loopback;
//! the control job runs out of the box (the built-in scenario), writes its trace, summary and
//! plot, tracks its reference, and refuses bad input naming the field and the value.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

mod common;
use common::{silo, value};

/// Kills the service when the test ends, however it ends.
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A service started as a user starts it (`silo serve`, `silo rig`), in `cwd`: the child,
/// the address it names on its first line (`listen = ADDR`), and the rest of its stdout.
fn listening(args: &[&str], cwd: &Path) -> (Child, String, BufReader<std::process::ChildStdout>) {
    let mut child = Child(
        Command::new(env!("CARGO_BIN_EXE_silo"))
            .args(args)
            .current_dir(cwd)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the service starts"),
    );
    let mut out = BufReader::new(child.0.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    let address = line
        .strip_prefix("listen = ")
        .unwrap_or_else(|| panic!("{line}"))
        .trim()
        .to_string();
    (child, address, out)
}

#[test]
fn silo_serve_names_its_port_and_answers_a_rig() {
    let tmp = tempfile::tempdir().unwrap();
    // the reader stays open: the service writes on after its first line
    let (_child, address, _out) = listening(
        &["serve", "--listen", "127.0.0.1:0", "--timeout-s", "5"],
        tmp.path(),
    );
    assert!(address.starts_with("127.0.0.1:"), "{address}");
    let stream = TcpStream::connect(&address).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut writer = stream.try_clone().unwrap();
    let mut reader = BufReader::new(stream);
    let mut ask = |message: &str| -> serde_json::Value {
        writer.write_all(message.as_bytes()).unwrap();
        writer.write_all(b"\n").unwrap();
        let mut reply = String::new();
        reader.read_line(&mut reply).unwrap();
        serde_json::from_str(&reply).unwrap_or_else(|e| panic!("{e}: {reply}"))
    };
    let configured = ask(
        r#"{"type":"configure","scenario":"silo-mini","control":{"reference":0.03,"actuators":{"gate":{"min":0.008,"max":0.02,"rate":0.02,"rest":0.015}},"mpc":{"horizon":10,"time_limit":10.0}}}"#,
    );
    assert_eq!(configured["type"], "configured", "{configured}");
    assert_eq!(configured["controller"], "mpc");
    assert_eq!(configured["actuators"][0], "gate");
    let a = ask(r#"{"type":"measurement","time":0.0,"mass":0.0502}"#);
    assert_eq!(a["type"], "actuation", "{a}");
    assert_eq!(a["safe"], false);
    assert_eq!(a["qp_status"], "solved");
    let d = a["orifice_diameter"].as_f64().unwrap();
    // the first move: within one sample's rate limit of the rest
    assert!((d - 0.015).abs() <= 0.02 * 0.02 + 1e-12, "{d}");
    let e = ask("not json");
    assert_eq!(e["type"], "error");
    let status = ask(r#"{"type":"status"}"#);
    assert_eq!(status["sessions"], 1, "{status}");
    assert_eq!(status["measurements"], 1);
}

#[test]
fn silo_serve_refuses_a_bad_timeout() {
    let tmp = tempfile::tempdir().unwrap();
    for (arg, shown) in [("--timeout-s=-1", "-1"), ("--timeout-s=0", "0")] {
        let (ok, _, stderr) = silo(&["serve", "--listen", "127.0.0.1:0", arg], tmp.path());
        assert!(!ok);
        assert!(
            stderr.contains(&format!("--timeout-s = {shown}")),
            "{stderr}"
        );
    }
}

#[test]
fn silo_control_runs_out_of_the_box_and_tracks_its_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let (ok, stdout, stderr) = silo(&["control"], tmp.path());
    assert!(ok, "{stderr}");
    let dir = tmp.path().join(value(&stdout, "output"));
    assert!(value(&stdout, "output").starts_with("silo-out/silo-mini-gate-001"));
    for f in ["trace.csv", "summary.txt", "control.png", "control.toml"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let png = std::fs::read(dir.join("control.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let csv = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert_eq!(
        header,
        "time [s],reference [kg/s],flow [kg/s],mass [kg],estimated_flow [kg/s],disturbance_gain [-],gate_diameter [m],qp_status [-],safe [-],solve_time [s]"
    );
    assert_eq!(csv.lines().count(), 1 + 75);
    assert_eq!(value(&stdout, "samples"), "75");
    assert_eq!(value(&stdout, "controller"), "mpc");
    assert_eq!(value(&stdout, "violations"), "0");
    assert_eq!(value(&stdout, "safe_actions"), "0");
    // a plant 44% stronger than the model, held within a few percent of four setpoints
    let rms: f64 = value(&stdout, "rms_error_kg_s").parse().unwrap();
    assert!(rms < 0.15 * 0.032, "{rms}");
    let settling: f64 = value(&stdout, "settling_time_s").parse().unwrap();
    assert!(settling < 0.2, "{settling}");
    for name in ["iae_kg", "overshoot", "qp_time_median_s", "qp_time_p99_s"] {
        let v: f64 = value(&stdout, name).parse().unwrap();
        assert!(v.is_finite() && v >= 0.0, "{name} = {v}");
    }
    let summary = std::fs::read_to_string(dir.join("summary.txt")).unwrap();
    assert_eq!(value(&summary, "iae_kg"), value(&stdout, "iae_kg"));
    // the template is the scenario just run, and runs as a file too, with the PID
    let (ok, template, _) = silo(&["control", "--template"], tmp.path());
    assert!(ok);
    assert_eq!(
        template,
        std::fs::read_to_string(dir.join("control.toml")).unwrap()
    );
    std::fs::write(tmp.path().join("c.toml"), &template).unwrap();
    let (ok, stdout, stderr) = silo(
        &[
            "control",
            "--scenario",
            "c.toml",
            "--controller",
            "pid",
            "--out",
            "pid",
        ],
        tmp.path(),
    );
    assert!(ok, "{stderr}");
    assert_eq!(value(&stdout, "controller"), "pid");
    assert_eq!(value(&stdout, "violations"), "0");
    assert_eq!(value(&stdout, "output"), "pid");
}

#[test]
fn silo_control_refuses_bad_input_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, template, _) = silo(&["control", "--template"], tmp.path());
    let cases = [
        // a value out of range
        (
            template.replace("max = 0.020", "max = 0.04"),
            "control.actuators.gate.max",
        ),
        // an unknown key
        (template.replace("rate = 0.02  ", "rates = 0.02"), "rates"),
        // a bad override of the plant's model
        (
            template.replace("alpha = 4.32", "alpah = 4.32"),
            "control.plant_model",
        ),
        (
            template.replace("orifice_density_ratio = 0.6", "orifice_density_ratio = 1.6"),
            "model.orifice_density_ratio",
        ),
        // a reference that goes back in time
        (
            template.replace("[0.3, 0.032]", "[-0.3, 0.032]"),
            "control.reference[1] time",
        ),
        (
            template.replace("duration = 1.5", "duration = -1.5"),
            "control.duration",
        ),
        (
            template.replace("controller = \"mpc\"", "controller = \"lqr\""),
            "lqr",
        ),
    ];
    for (k, (text, field)) in cases.iter().enumerate() {
        assert_ne!(text, &template, "case {k} changed nothing");
        let file = format!("bad{k}.toml");
        std::fs::write(tmp.path().join(&file), text).unwrap();
        let (ok, _, stderr) = silo(&["control", "--scenario", &file], tmp.path());
        assert!(!ok, "case {k} ran");
        assert!(stderr.contains(field), "case {k}: {field} not in {stderr}");
    }
}

#[test]
fn silo_control_drives_the_dem_plant() {
    let tmp = tempfile::tempdir().unwrap();
    let scenario = r#"
name = "tiny-dem"
[silo]
radius = 0.01
orifice_diameter = 0.01
[grains]
diameter = 0.002
density = 2000.0
friction = 0.55
restitution = 0.5
youngs_modulus = 5e6
poisson_ratio = 0.3
[fill]
height = 0.02
bulk_density = 1124.0
[dem]
grains = 250
settle_time = 0.1
[control]
duration = 0.1
plant = "dem"
reference = 0.01
[control.actuators.gate]
min = 0.007
max = 0.014
rate = 0.02
rest = 0.01
[control.mpc]
horizon = 10
time_limit = 10.0
[control.sensor]
noise_std = 2e-5
"#;
    std::fs::write(tmp.path().join("dem.toml"), scenario).unwrap();
    let (ok, stdout, stderr) = silo(
        &["control", "--scenario", "dem.toml", "--threads", "1"],
        tmp.path(),
    );
    assert!(ok, "{stderr}");
    assert_eq!(value(&stdout, "plant"), "dem");
    assert_eq!(value(&stdout, "samples"), "5");
    assert_eq!(value(&stdout, "violations"), "0");
    let dir = tmp.path().join(value(&stdout, "output"));
    assert!(dir.join("settled.ckpt").is_file());
    // grains left the silo
    let m: f64 = value(&stdout, "final_mass_kg").parse().unwrap();
    assert!(m > 0.0 && m < 250.0 * 2000.0 * std::f64::consts::PI / 6.0 * 0.002f64.powi(3));
    // the ODE plant's overrides have no meaning for the DEM
    std::fs::write(
        tmp.path().join("bad.toml"),
        format!("{scenario}[control.plant_model]\nalpha = 4.0\n"),
    )
    .unwrap();
    let (ok, _, stderr) = silo(&["control", "--scenario", "bad.toml"], tmp.path());
    assert!(!ok);
    assert!(stderr.contains("control.plant_model"), "{stderr}");
}

#[test]
fn silo_control_drives_a_simulated_rig_over_tcp_as_it_drives_the_plant_itself() {
    let tmp = tempfile::tempdir().unwrap();
    let (ok, template, _) = silo(&["control", "--template"], tmp.path());
    assert!(ok);
    // the rig simulates the template's ODE plant, for one controller
    std::fs::write(tmp.path().join("rig.toml"), &template).unwrap();
    let (mut rig, address, _out) = listening(
        &[
            "rig",
            "--scenario",
            "rig.toml",
            "--listen",
            "127.0.0.1:0",
            "--connections",
            "1",
        ],
        tmp.path(),
    );
    // the controller's side: the plant is the rig (its model keys are the rig's business)
    let head = &template[..template.find("[control.plant_model]").unwrap()];
    let control = head.replace(
        "plant = \"ode\"",
        &format!("plant = \"tcp\"\nrig = \"{address}\""),
    );
    assert_ne!(control, head, "the template names its plant");
    // a rig's QP may take one sample period (20 ms) of wall clock; the run in process waits
    // for every QP. On a loaded host a QP can take longer than 20 ms, and then the two runs
    // differ: the comparison gives the rig run the in-process run's limit
    let control = control.replace(
        "[control.mpc]\n",
        &format!(
            "[control.mpc]\ntime_limit = {:?}\n",
            silo::silo_control::SIMULATION_QP_TIME_LIMIT
        ),
    );
    assert!(
        control.contains("time_limit = "),
        "the template has [control.mpc]"
    );
    std::fs::write(tmp.path().join("tcp.toml"), &control).unwrap();
    let (ok, remote, stderr) = silo(
        &["control", "--scenario", "tcp.toml", "--out", "tcp"],
        tmp.path(),
    );
    assert!(ok, "{stderr}");
    assert_eq!(value(&remote, "plant"), "tcp");
    // the simulated rig reports its truth, so the run is scored on it
    assert_eq!(value(&remote, "flow_scored"), "truth");
    let (ok, direct, stderr) = silo(&["control", "--out", "direct"], tmp.path());
    assert!(ok, "{stderr}");
    // numbers cross the wire bit for bit: the same trace as the plant driven in process
    for name in ["iae_kg", "rms_error_kg_s", "violations", "final_mass_kg"] {
        assert_eq!(value(&remote, name), value(&direct, name), "{name}");
    }
    let trace = |d: &str| std::fs::read_to_string(tmp.path().join(d).join("trace.csv")).unwrap();
    let strip = |t: String| -> Vec<String> {
        // all but the solve time (the last column)
        t.lines()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string())
            .collect()
    };
    assert_eq!(strip(trace("tcp")), strip(trace("direct")));
    assert!(
        rig.0.wait().unwrap().success(),
        "the rig ends after its one controller"
    );

    // a rig that is not there, and a missing address, are named
    let free = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    std::fs::write(
        tmp.path().join("absent.toml"),
        control.replace(&address, &free.to_string()),
    )
    .unwrap();
    let (ok, _, stderr) = silo(&["control", "--scenario", "absent.toml"], tmp.path());
    assert!(!ok);
    assert!(
        stderr.contains("control.rig") && stderr.contains("cannot reach the rig"),
        "{stderr}"
    );
    std::fs::write(
        tmp.path().join("noaddr.toml"),
        control.replace(&format!("rig = \"{address}\""), ""),
    )
    .unwrap();
    let (ok, _, stderr) = silo(&["control", "--scenario", "noaddr.toml"], tmp.path());
    assert!(!ok);
    assert!(stderr.contains("control.rig"), "{stderr}");
}

#[test]
fn silo_serve_stops_cleanly_on_ctrl_c() {
    let tmp = tempfile::tempdir().unwrap();
    let (mut child, address, mut out) =
        listening(&["serve", "--listen", "127.0.0.1:0"], tmp.path());
    // a client is connected when the signal comes
    let _client = TcpStream::connect(&address).unwrap();
    let pid = child.0.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-INT", &pid])
            .status()
            .unwrap()
            .success()
    );
    let status = child.0.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut out, &mut rest).unwrap();
    assert!(rest.contains("stopped = ctrl-c"), "{rest}");
}
