//! A rig over TCP as a [`Plant`]: [`TcpPlant`] connects to a rig that listens, sends it each
//! sample's actuation and waits for the reading at the sample's end. Newline-delimited JSON,
//! the mirror of `silo serve`'s protocol ([`crate::serve`]): there the rig is the client and
//! asks for actuations; here the controller is the client and the rig answers with
//! measurements. One message per line, UTF-8, numbers in SI units.
//!
//! The controller's side sends:
//!
//! ```text
//! {"type":"read"}
//! {"type":"actuation","time":0.0,"dt":0.02,"surcharge":0.0,"amplitude":0.0,"orifice_diameter":0.015}
//! ```
//!
//! `read` asks for the reading now, without advancing (the first of a run). `actuation` asks
//! the rig to hold the input from `time` \[s\] over `dt` \[s\] and to answer at the end of that
//! sample. The rig answers each with
//!
//! ```text
//! {"type":"measurement","time":0.02,"mass":0.04987}
//! ```
//!
//! `time` \[s\] since the orifice opened and `mass` \[kg\], the load cell's reading (see
//! [`crate::LoadCell`]). A simulated rig may add what it knows and a rig does not,
//! `"true_mass"` \[kg\] and `"interval_flow"` [kg/s] (the mean flow over the sample): they become
//! [`Plant::truth`], for scoring a run. A rig that cannot go on answers
//! `{"type":"error","message":"..."}`, which becomes a [`ControlError::Plant`]; so does a
//! reading that does not arrive within the read timeout, a closed connection or a malformed
//! line. The rig keeps time (it answers when the sample is over), so a loop on a `TcpPlant`
//! runs as fast as the rig answers.
//!
//! Like every plant, a `TcpPlant` clamps nothing: it sends what it is given and counts what
//! breaks the actuator limits.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use silo_model::ode::jacobian::Input;

use crate::actuators::{ActuatorSet, Violations};
use crate::error::{ControlError, Result};
use crate::plant::{Measurement, Plant, PlantTruth};

/// What the controller's side sends to the rig.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PlantRequest {
    /// the reading now, without advancing
    Read,
    /// hold this input over the next sample and answer at its end
    Actuation {
        /// start of the sample, since the orifice opened \[s\]
        time: f64,
        /// length of the sample \[s\]
        dt: f64,
        /// surcharge sigma_0 \[Pa\]
        surcharge: f64,
        /// vibration amplitude A \[m\]
        amplitude: f64,
        /// gate diameter D_o \[m\]
        orifice_diameter: f64,
    },
}

/// What the rig answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PlantReply {
    /// a reading of the load cell
    Measurement {
        /// when the reading was delivered, since the orifice opened \[s\]
        time: f64,
        /// the reading \[kg\]
        mass: f64,
        /// a simulated rig's true mass in the silo \[kg\]
        #[serde(default, skip_serializing_if = "Option::is_none")]
        true_mass: Option<f64>,
        /// a simulated rig's mean outflow over the sample [kg/s]
        #[serde(default, skip_serializing_if = "Option::is_none")]
        interval_flow: Option<f64>,
    },
    /// the rig cannot go on
    Error {
        /// why
        message: String,
    },
}

impl PlantReply {
    /// The reply of a simulated rig to a request, from its reading and (optionally) its truth.
    pub fn measurement(m: &Measurement, truth: Option<PlantTruth>) -> Self {
        PlantReply::Measurement {
            time: m.time,
            mass: m.mass,
            true_mass: truth.map(|t| t.mass),
            interval_flow: truth.map(|t| t.interval_flow),
        }
    }
}

/// A rig over a TCP connection (see the module's notes).
#[derive(Debug)]
pub struct TcpPlant {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    actuators: ActuatorSet,
    input: Input,
    in_force: Input,
    time: f64,
    violations: Violations,
    truth: Option<PlantTruth>,
    line: String,
}

impl TcpPlant {
    /// Connects to the rig at `address`, checking the inputs it is sent against `actuators`,
    /// with `initial` in force before the first sample. A reading must arrive within
    /// `read_timeout` of its request.
    pub fn connect(
        address: impl ToSocketAddrs,
        actuators: ActuatorSet,
        initial: Input,
        read_timeout: Duration,
    ) -> Result<Self> {
        let io = |what: &str, e: std::io::Error| ControlError::Plant(format!("{what}: {e}"));
        let stream = TcpStream::connect(address).map_err(|e| io("cannot reach the rig", e))?;
        stream
            .set_read_timeout(Some(read_timeout.max(Duration::from_millis(1))))
            .map_err(|e| io("cannot set the read timeout", e))?;
        stream
            .set_nodelay(true)
            .map_err(|e| io("cannot set TCP_NODELAY", e))?;
        let writer = stream
            .try_clone()
            .map_err(|e| io("cannot split the connection", e))?;
        Ok(Self {
            reader: BufReader::new(stream),
            writer,
            actuators,
            input: initial,
            in_force: initial,
            time: 0.0,
            violations: Violations::default(),
            truth: None,
            line: String::new(),
        })
    }

    /// The time of the last reading, since the orifice opened \[s\].
    pub fn time(&self) -> f64 {
        self.time
    }

    fn exchange(&mut self, request: &PlantRequest) -> Result<Measurement> {
        let mut text = serde_json::to_string(request)
            .map_err(|e| ControlError::Plant(format!("cannot encode the request: {e}")))?;
        text.push('\n');
        self.writer
            .write_all(text.as_bytes())
            .map_err(|e| ControlError::Plant(format!("cannot send to the rig: {e}")))?;
        self.line.clear();
        let n = self.reader.read_line(&mut self.line).map_err(|e| {
            ControlError::Plant(match e.kind() {
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
                    "the rig sent no reading within the read timeout".to_string()
                }
                _ => format!("cannot read from the rig: {e}"),
            })
        })?;
        if n == 0 {
            return Err(ControlError::Plant("the rig closed the connection".into()));
        }
        let reply: PlantReply = serde_json::from_str(self.line.trim_end()).map_err(|e| {
            ControlError::Plant(format!(
                "malformed reply from the rig ({e}): {}",
                self.line.trim_end()
            ))
        })?;
        match reply {
            PlantReply::Error { message } => {
                Err(ControlError::Plant(format!("the rig reports: {message}")))
            }
            PlantReply::Measurement {
                time,
                mass,
                true_mass,
                interval_flow,
            } => {
                if !time.is_finite() {
                    return Err(ControlError::Plant(format!(
                        "the rig sent a reading at time = {time}"
                    )));
                }
                self.time = time;
                if let (Some(m), Some(q)) = (true_mass, interval_flow) {
                    self.truth = Some(PlantTruth {
                        time,
                        mass: m,
                        interval_flow: q,
                    });
                }
                Ok(Measurement { time, mass })
            }
        }
    }
}

impl Plant for TcpPlant {
    fn apply(&mut self, input: Input) {
        self.input = input;
    }

    fn advance(&mut self, dt: f64) -> Result<Measurement> {
        crate::plant::check_sample_period(dt)?;
        self.violations += self.actuators.check(&self.in_force, &self.input, dt);
        self.in_force = self.input;
        let u = self.input;
        self.exchange(&PlantRequest::Actuation {
            time: self.time,
            dt,
            surcharge: u.surcharge,
            amplitude: u.amplitude,
            orifice_diameter: u.orifice_diameter,
        })
    }

    fn read(&mut self) -> Result<Measurement> {
        self.exchange(&PlantRequest::Read)
    }

    fn violations(&self) -> Violations {
        self.violations
    }

    fn truth(&self) -> Option<PlantTruth> {
        self.truth
    }
}

/// Answers one controller's requests on `stream` with a simulated `plant`: the rig's side of
/// the protocol above, for trying a controller against a simulated rig (`silo rig`) and for
/// tests. Each reply carries the plant's truth where it has one. A malformed request gets an
/// error reply and the connection stays up; a plant that fails is reported to the controller
/// as an error reply and ends the session. Returns the number of actuations served when the
/// controller hangs up.
pub fn serve_rig(stream: TcpStream, plant: &mut dyn Plant) -> std::io::Result<usize> {
    stream.set_nodelay(true)?;
    let mut writer = stream.try_clone()?;
    let mut actuations = 0;
    let mut line = String::new();
    let mut reader = BufReader::new(stream);
    loop {
        line.clear();
        if reader.read_line(&mut line)? == 0 {
            return Ok(actuations);
        }
        let text = line.trim_end();
        if text.is_empty() {
            continue;
        }
        let (reply, fatal) = match serde_json::from_str::<PlantRequest>(text) {
            Err(e) => (
                PlantReply::Error {
                    message: format!("malformed request ({e}): {text}"),
                },
                false,
            ),
            Ok(request) => {
                let reading = match request {
                    PlantRequest::Read => plant.read(),
                    PlantRequest::Actuation {
                        dt,
                        surcharge,
                        amplitude,
                        orifice_diameter,
                        ..
                    } => {
                        actuations += 1;
                        plant.apply(Input {
                            surcharge,
                            amplitude,
                            orifice_diameter,
                        });
                        plant.advance(dt)
                    }
                };
                match reading {
                    Ok(m) => (PlantReply::measurement(&m, plant.truth()), false),
                    Err(e) => (
                        PlantReply::Error {
                            message: e.to_string(),
                        },
                        true,
                    ),
                }
            }
        };
        let mut out = serde_json::to_string(&reply).map_err(std::io::Error::other)?;
        out.push('\n');
        writer.write_all(out.as_bytes())?;
        if fatal {
            return Ok(actuations);
        }
    }
}
