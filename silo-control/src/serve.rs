//! The controller as a TCP service for a rig (`silo serve`): newline-delimited JSON, one
//! message per line (UTF-8, at most [`MAX_LINE`] bytes), SI units. The rig is the client: it
//! configures a controller, then sends each load-cell reading and applies the actuation it gets
//! back. Every client line gets exactly one reply line, in order; the server also sends the
//! safe action on its own when readings stop (see *Timeout*).
//!
//! **Client to server.**
//!
//! ```text
//! {"type":"configure","scenario":"silo-mini","control":{"reference":0.031,"actuators":{"gate":{"min":0.008,"max":0.02,"rate":0.02,"rest":0.015}}}}
//! {"type":"measurement","time":0.0,"mass":0.05027}
//! {"type":"setpoint","flow":0.035}
//! {"type":"status"}
//! ```
//!
//! * `configure`: `scenario` is the controller's model, a scenario as a JSON object (the keys
//!   of the scenario TOML) or the name of a built-in one (`"silo-mini"`, `"paper"`); `control`
//!   is the `[control]` section of a control scenario ([`ControlConfig`]) without the keys of
//!   the simulated plant (`duration`, `plant`, `plant_model`, `plant_fill`, refused here: the
//!   rig is the plant). Configuring again replaces the session's controller.
//! * `measurement`: a reading of the load cell, `time` \[s\] since the orifice opened (never
//!   earlier than the last reading's) and `mass` \[kg\] (see [`crate::LoadCell`]). The first
//!   reading starts the estimator (from the reading itself for a silo load cell, unless
//!   `control.initial_mass` says otherwise).
//! * `setpoint`: from now on track the constant flow `flow` [kg/s] (it replaces the configured
//!   reference).
//! * `status`: how many sessions are live, whether this one is configured, how many readings it
//!   has had.
//!
//! **Server to client.**
//!
//! ```text
//! {"type":"configured","controller":"mpc","sample_period":0.02,"horizon":40,"flow_scale":0.0311,"actuators":["gate"],"timeout":1.0}
//! {"type":"actuation","time":0.0,"surcharge":0.0,"amplitude":0.0,"orifice_diameter":0.0151,"safe":false,"qp_status":"solved","reference":0.031,"estimated_mass":0.05027,"estimated_flow":0.0,"solve_time":0.0002}
//! {"type":"setpoint-changed","flow":0.035}
//! {"type":"status","sessions":2,"configured":true,"measurements":75}
//! {"type":"error","message":"measurement before configure: send {\"type\":\"configure\", ...} first"}
//! {"type":"actuation","time":1.02,"surcharge":0.0,"amplitude":0.0,"orifice_diameter":0.0151,"safe":true,"qp_status":"not-used","reason":"timeout"}
//! ```
//!
//! * `actuation` answers a measurement: the input [Pa, m, m] to hold from `time` over the next
//!   sample (within every bound and rate limit), whether it is the safe action (`safe`, with
//!   `reason`: `"qp-failed"` or `"timeout"`), how the QP ended (`qp_status`: `solved`,
//!   `almost-solved`, `primal-infeasible`, `max-iterations`, `max-time`, `numerical-error`,
//!   `setup-failed`, `non-finite`; `not-used` for a PID and a timeout), the reference of the
//!   sample [kg/s], the estimator's mass \[kg\] and flow [kg/s], the QP's time \[s\].
//! * `error` answers a line that could not be used and names the problem: malformed JSON, an
//!   unknown `type`, a missing or unknown key (with its path, e.g. `control.actuators.gate`),
//!   a value out of range (``invalid `control.actuators.gate.max` = 0.04: ...``), a measurement
//!   before `configure` or going back in time. The session goes on as before the line; only a
//!   line longer than [`MAX_LINE`] closes the connection (after its error). Blank lines are
//!   ignored.
//!
//! **Timeout.** Once a session has had a reading, if no further reading arrives within the
//! timeout the server sends the safe action, `safe: true, reason: "timeout"`, and again after
//! each further timeout while the readings stay away: with `control.mpc.safe_action = "hold"`
//! (the default) the last input, with `"toward-rest"` each actuator moved toward its rest value
//! as far as its rate limit allows over the timeout. The next reading restarts the session's
//! estimator from that reading (its prediction cannot bridge the gap): the mass in the silo
//! from the reading (for a scale, the fill less the discharged mass read), the flow's
//! disturbance as it had learnt it; the last input sent is the one the next moves count from.
//!
//! **Sessions.** Each connection has its own controller state; a client that disconnects frees
//! it. [`Sessions::live`] counts the connections open now.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use silo_model::{FlowModel, Scenario, Schedule};
use tokio::io::{AsyncBufRead, AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream, ToSocketAddrs};
use tokio::time::Instant;

use crate::actuators::Channel;
use crate::config::{ControlConfig, ControllerKind, Resolved};
use crate::mpc::{QpStatus, SafeAction};
use crate::plant::Measurement;
use crate::{Controller, Input};

/// The longest line a client may send \[bytes\] (1 MiB: a configure message with a full
/// scenario is a few kB).
pub const MAX_LINE: usize = 1 << 20;

/// Settings of a [`Server`].
#[derive(Debug, Clone, PartialEq)]
pub struct ServeOptions {
    /// how long a configured session may go without a reading before the safe action is sent
    pub timeout: Duration,
    /// report each session's start and end on stderr
    pub log: bool,
}

impl Default for ServeOptions {
    /// A timeout of 1 s (50 samples at 20 ms: long past any scheduling hiccup, short against a
    /// 1.6 s silo-mini discharge), no log.
    fn default() -> Self {
        Self {
            timeout: Duration::from_secs(1),
            log: false,
        }
    }
}

/// What a client sends (see the module's notes). The server reads these by hand, so that an
/// error can name the key's path; the type is here for Rust clients.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
pub enum Request {
    /// set up (or replace) the session's controller
    Configure {
        /// the controller's model: a scenario, or the name of a built-in one
        scenario: ScenarioSpec,
        /// the `[control]` section, without the simulated plant's keys
        control: Box<ControlConfig>,
    },
    /// a load-cell reading
    Measurement {
        /// since the orifice opened \[s\]
        time: f64,
        /// the reading \[kg\]
        mass: f64,
    },
    /// track this constant flow from now on
    Setpoint {
        /// Q_ref [kg/s]
        flow: f64,
    },
    /// how the server and this session stand
    Status,
}

/// The model of a `configure`: a built-in scenario by name, or one in full.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ScenarioSpec {
    /// `"silo-mini"` or `"paper"`
    Named(String),
    /// a scenario, as its TOML keys
    Inline(Box<Scenario>),
}

/// Why an actuation is the safe action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SafeReason {
    /// the sample's QP was not solved
    QpFailed,
    /// no reading arrived within the timeout
    Timeout,
}

/// The answer to a measurement (or a timeout).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Actuation {
    /// from when to hold the input: the reading's time (after a timeout, the last reading's
    /// time plus the time waited) \[s\]
    pub time: f64,
    /// surcharge sigma_0 \[Pa\]
    pub surcharge: f64,
    /// vibration amplitude A \[m\]
    pub amplitude: f64,
    /// gate diameter D_o \[m\]
    pub orifice_diameter: f64,
    /// whether this is the safe action
    pub safe: bool,
    /// how the sample's QP ended
    pub qp_status: QpStatus,
    /// why the safe action was taken
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<SafeReason>,
    /// the reference for the sample [kg/s]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<f64>,
    /// the estimator's mass in the silo \[kg\]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimated_mass: Option<f64>,
    /// the estimator's flow rate [kg/s]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimated_flow: Option<f64>,
    /// time spent on the QP \[s\]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solve_time: Option<f64>,
}

impl Actuation {
    /// The input to apply.
    pub fn input(&self) -> Input {
        Input {
            surcharge: self.surcharge,
            amplitude: self.amplitude,
            orifice_diameter: self.orifice_diameter,
        }
    }
}

/// What the server sends (see the module's notes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
pub enum Reply {
    /// the answer to `configure`
    Configured {
        /// the controller
        controller: ControllerKind,
        /// its sample period \[s\]
        sample_period: f64,
        /// its horizon \[samples\]
        horizon: usize,
        /// its flow scale [kg/s]
        flow_scale: f64,
        /// the actuators it moves
        actuators: Vec<Channel>,
        /// the server's timeout \[s\]
        timeout: f64,
    },
    /// the answer to a measurement, or the safe action after a timeout
    Actuation(Actuation),
    /// the answer to `setpoint`
    SetpointChanged {
        /// the new Q_ref [kg/s]
        flow: f64,
    },
    /// the answer to `status`
    Status {
        /// connections open now
        sessions: usize,
        /// whether this session is configured
        configured: bool,
        /// readings this session's controller has had
        measurements: usize,
    },
    /// a line that could not be used
    Error {
        /// what was wrong, naming the key or the problem
        message: String,
    },
}

/// The count of live sessions, shared with the server.
#[derive(Debug, Clone, Default)]
pub struct Sessions(Arc<AtomicUsize>);

impl Sessions {
    /// Connections open now.
    pub fn live(&self) -> usize {
        self.0.load(Ordering::SeqCst)
    }

    fn open(&self) -> SessionGuard {
        self.0.fetch_add(1, Ordering::SeqCst);
        SessionGuard(self.0.clone())
    }
}

/// Counts a session while it lives.
struct SessionGuard(Arc<AtomicUsize>);

impl Drop for SessionGuard {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// The controller service: a listening socket and its sessions.
#[derive(Debug)]
pub struct Server {
    listener: TcpListener,
    sessions: Sessions,
    options: ServeOptions,
}

impl Server {
    /// Listens on `address` (port 0: any free port, see [`Server::local_addr`]).
    pub async fn bind(address: impl ToSocketAddrs, options: ServeOptions) -> std::io::Result<Self> {
        Ok(Self {
            listener: TcpListener::bind(address).await?,
            sessions: Sessions::default(),
            options,
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// The count of its live sessions.
    pub fn sessions(&self) -> Sessions {
        self.sessions.clone()
    }

    /// Serves until the task is dropped: one tokio task per connection. A failed accept (out
    /// of file descriptors, say) is reported on stderr and retried after 100 ms.
    pub async fn run(self) -> std::io::Result<()> {
        let mut id: u64 = 0;
        loop {
            match self.listener.accept().await {
                Ok((stream, peer)) => {
                    id += 1;
                    let guard = self.sessions.open();
                    let sessions = self.sessions.clone();
                    let options = self.options.clone();
                    tokio::spawn(async move {
                        if options.log {
                            eprintln!("session {id} from {peer}: open");
                        }
                        let end = serve_connection(stream, &sessions, &options).await;
                        drop(guard);
                        if options.log {
                            match end {
                                Ok(()) => eprintln!("session {id}: closed"),
                                Err(e) => eprintln!("session {id}: closed ({e})"),
                            }
                        }
                    });
                }
                Err(e) => {
                    eprintln!("accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        }
    }
}

/// One line from the client.
enum Incoming {
    Line(Vec<u8>),
    TooLong,
    Closed,
}

/// The next line (cancel safe: a partial line stays in `buf`).
async fn next_line<R: AsyncBufRead + Unpin>(
    reader: &mut R,
    buf: &mut Vec<u8>,
) -> std::io::Result<Incoming> {
    loop {
        let room = (MAX_LINE + 1).saturating_sub(buf.len()) as u64;
        let n = (&mut *reader).take(room).read_until(b'\n', buf).await?;
        if buf.last() == Some(&b'\n') {
            buf.pop();
            if buf.last() == Some(&b'\r') {
                buf.pop();
            }
            return Ok(Incoming::Line(std::mem::take(buf)));
        }
        if buf.len() > MAX_LINE {
            return Ok(Incoming::TooLong);
        }
        if n == 0 {
            // the end of the stream; a last line without its newline still counts
            return Ok(if buf.is_empty() {
                Incoming::Closed
            } else {
                Incoming::Line(std::mem::take(buf))
            });
        }
    }
}

async fn send(writer: &mut tokio::net::tcp::OwnedWriteHalf, reply: &Reply) -> std::io::Result<()> {
    let mut text = serde_json::to_string(reply).map_err(std::io::Error::other)?;
    text.push('\n');
    writer.write_all(text.as_bytes()).await
}

async fn serve_connection(
    stream: TcpStream,
    sessions: &Sessions,
    options: &ServeOptions,
) -> std::io::Result<()> {
    stream.set_nodelay(true)?;
    let (read, mut writer) = stream.into_split();
    let mut reader = BufReader::new(read);
    let mut buf = Vec::new();
    let mut session = Session::default();
    loop {
        let deadline = session.deadline(options.timeout);
        let timeout = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            incoming = next_line(&mut reader, &mut buf) => match incoming? {
                Incoming::Closed => return Ok(()),
                Incoming::TooLong => {
                    let message = format!(
                        "a line longer than {MAX_LINE} bytes: closing the connection"
                    );
                    send(&mut writer, &Reply::Error { message }).await?;
                    return Ok(());
                }
                Incoming::Line(bytes) => {
                    if let Some(reply) = session.handle(&bytes, sessions, options) {
                        send(&mut writer, &reply).await?;
                    }
                }
            },
            () = timeout => {
                let reply = session.timed_out(options.timeout);
                send(&mut writer, &reply).await?;
            }
        }
    }
}

/// A configured session.
struct Active {
    model: FlowModel,
    config: ControlConfig,
    resolved: Resolved,
    reference: Schedule,
    /// None before the first reading
    controller: Option<Box<dyn Controller + Send>>,
    /// a timeout fired since the last reading: the next one restarts the estimator
    gap: bool,
    window: Vec<f64>,
    last_input: Input,
    last_time: Option<f64>,
    /// when the last reading arrived, or the last timeout fired
    last_seen: Option<Instant>,
    /// the time waited since the last reading \[s\]
    waited: f64,
    measurements: usize,
}

#[derive(Default)]
struct Session {
    active: Option<Active>,
}

fn error(message: impl Into<String>) -> Reply {
    Reply::Error {
        message: message.into(),
    }
}

/// Deserialises `value` into `T`, naming the path of a bad key.
fn decode<T: serde::de::DeserializeOwned>(value: Value, what: &str) -> Result<T, String> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        if path == "." || path.is_empty() {
            format!("{what}: {}", e.inner())
        } else {
            format!("{what}: `{path}`: {}", e.inner())
        }
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ConfigureBody {
    scenario: Value,
    control: ControlConfig,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MeasurementBody {
    time: f64,
    mass: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SetpointBody {
    flow: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StatusBody {}

impl Session {
    /// When the safe action is due: a timeout after the last reading (or the last timeout).
    fn deadline(&self, timeout: Duration) -> Option<Instant> {
        let a = self.active.as_ref()?;
        a.last_seen.map(|t| t + timeout)
    }

    /// The reply to one line (None for a blank line).
    fn handle(
        &mut self,
        bytes: &[u8],
        sessions: &Sessions,
        options: &ServeOptions,
    ) -> Option<Reply> {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return Some(error("a line that is not UTF-8 text"));
        };
        if text.trim().is_empty() {
            return None;
        }
        Some(match self.dispatch(text, sessions, options) {
            Ok(reply) => reply,
            Err(message) => error(message),
        })
    }

    fn dispatch(
        &mut self,
        text: &str,
        sessions: &Sessions,
        options: &ServeOptions,
    ) -> Result<Reply, String> {
        let value: Value =
            serde_json::from_str(text).map_err(|e| format!("malformed JSON: {e}"))?;
        let Value::Object(mut map) = value else {
            return Err("a message is a JSON object with a `type`".into());
        };
        let kind = match map.remove("type") {
            Some(Value::String(s)) => s,
            Some(other) => return Err(format!("`type` must be a string, not {other}")),
            None => {
                return Err("missing `type`: configure, measurement, setpoint or status".into());
            }
        };
        let body = Value::Object(map);
        match kind.as_str() {
            "configure" => self.configure(decode(body, "configure")?, options),
            "measurement" => {
                let m: MeasurementBody = decode(body, "measurement")?;
                self.measurement(m.time, m.mass)
            }
            "setpoint" => {
                let s: SetpointBody = decode(body, "setpoint")?;
                self.setpoint(s.flow)
            }
            "status" => {
                let _: StatusBody = decode(body, "status")?;
                Ok(Reply::Status {
                    sessions: sessions.live(),
                    configured: self.active.is_some(),
                    measurements: self.active.as_ref().map_or(0, |a| a.measurements),
                })
            }
            other => Err(format!(
                "unknown message type `{other}`: configure, measurement, setpoint or status"
            )),
        }
    }

    fn configure(&mut self, body: ConfigureBody, options: &ServeOptions) -> Result<Reply, String> {
        let scenario = match body.scenario {
            Value::String(name) => match name.as_str() {
                "silo-mini" => Scenario::silo_mini(),
                "paper" => Scenario::paper(),
                other => {
                    return Err(format!(
                        "configure: unknown built-in scenario `{other}`: \"silo-mini\", \"paper\" or a scenario object"
                    ));
                }
            },
            value @ Value::Object(_) => {
                let s: Scenario = decode(value, "configure: scenario")?;
                s.validate()
                    .map_err(|e| format!("configure: scenario: {e}"))?;
                s
            }
            other => {
                return Err(format!(
                    "configure: `scenario` must be a built-in name or a scenario object, not {other}"
                ));
            }
        };
        let config = body.control;
        if let Some(key) = config.plant_keys().first() {
            return Err(format!(
                "configure: `control.{key}` describes silo control's simulated plant; here the rig is the plant"
            ));
        }
        let model = FlowModel::new(&scenario).map_err(|e| format!("configure: scenario: {e}"))?;
        let resolved = config
            .resolve(&model, None)
            .map_err(|e| format!("configure: {e}"))?;
        // build once now, so that every error shows at configure
        resolved
            .build(&model, model.initial_mass, resolved.initial)
            .map_err(|e| format!("configure: {e}"))?;
        let reply = Reply::Configured {
            controller: resolved.kind,
            sample_period: resolved.sample_period(),
            horizon: resolved.horizon(),
            flow_scale: resolved.flow_scale,
            actuators: resolved.actuators.active(),
            timeout: options.timeout.as_secs_f64(),
        };
        self.active = Some(Active {
            window: vec![0.0; resolved.horizon().max(1)],
            last_input: resolved.initial,
            reference: config.reference.clone(),
            model,
            config,
            resolved,
            controller: None,
            last_time: None,
            last_seen: None,
            waited: 0.0,
            measurements: 0,
            gap: false,
        });
        Ok(reply)
    }

    fn measurement(&mut self, time: f64, mass: f64) -> Result<Reply, String> {
        let Some(a) = self.active.as_mut() else {
            return Err(
                "measurement before configure: send {\"type\":\"configure\", ...} first".into(),
            );
        };
        if !time.is_finite() {
            return Err(format!(
                "measurement: invalid `time` = {time}: must be a finite time [s]"
            ));
        }
        if !mass.is_finite() {
            return Err(format!(
                "measurement: invalid `mass` = {mass}: a load-cell reading must be finite [kg]"
            ));
        }
        if let Some(last) = a.last_time
            && time < last
        {
            return Err(format!(
                "measurement: invalid `time` = {time}: earlier than the last reading's {last} s"
            ));
        }
        let m = Measurement { time, mass };
        if a.controller.is_none() {
            let initial_mass = a.resolved.initial_mass(&a.config, &a.model, &m);
            let c = a
                .resolved
                .build(&a.model, initial_mass, a.last_input)
                .map_err(|e| format!("measurement: cannot start the controller: {e}"))?;
            a.controller = Some(c);
        }
        let dt = a.resolved.sample_period();
        for (i, r) in a.window.iter_mut().enumerate() {
            *r = a.reference.value(time + (i as f64 + 0.5) * dt);
        }
        let Some(controller) = a.controller.as_mut() else {
            return Err("measurement: no controller".into());
        };
        if a.gap {
            controller
                .restart(&m, a.last_input)
                .map_err(|e| format!("measurement: cannot restart the controller: {e}"))?;
            a.gap = false;
        }
        let result = controller
            .step(&m, &a.window)
            .map_err(|e| format!("measurement: {e}"))?;
        a.last_input = result.input;
        a.last_time = Some(time);
        a.last_seen = Some(Instant::now());
        a.waited = 0.0;
        a.measurements += 1;
        let u = result.input;
        Ok(Reply::Actuation(Actuation {
            time,
            surcharge: u.surcharge,
            amplitude: u.amplitude,
            orifice_diameter: u.orifice_diameter,
            safe: result.safe,
            qp_status: result.qp_status,
            reason: result.safe.then_some(SafeReason::QpFailed),
            reference: Some(a.window[0]),
            estimated_mass: Some(result.estimate.mass),
            estimated_flow: Some(result.estimate.flow),
            solve_time: Some(result.solve_time.as_secs_f64()),
        }))
    }

    fn setpoint(&mut self, flow: f64) -> Result<Reply, String> {
        let Some(a) = self.active.as_mut() else {
            return Err(
                "setpoint before configure: send {\"type\":\"configure\", ...} first".into(),
            );
        };
        if !(flow.is_finite() && flow >= 0.0) {
            return Err(format!(
                "setpoint: invalid `flow` = {flow}: must be a finite flow rate >= 0 [kg/s]"
            ));
        }
        a.reference = Schedule::Constant(flow);
        Ok(Reply::SetpointChanged { flow })
    }

    /// The safe action after `timeout` without a reading.
    fn timed_out(&mut self, timeout: Duration) -> Reply {
        let Some(a) = self.active.as_mut() else {
            return error("internal: a timeout without a session");
        };
        let waited = timeout.as_secs_f64();
        let set = &a.resolved.actuators;
        let target = match a.resolved.mpc.safe_action {
            SafeAction::Hold => a.last_input,
            SafeAction::TowardRest => set.rest_input(),
        };
        let u = set.reachable(&a.last_input, &target, waited);
        a.last_input = u;
        a.waited += waited;
        a.last_seen = Some(Instant::now());
        // the estimator cannot bridge the gap: the next reading restarts its mass (and keeps
        // the disturbance it learnt)
        a.gap = true;
        Reply::Actuation(Actuation {
            time: a.last_time.unwrap_or(0.0) + a.waited,
            surcharge: u.surcharge,
            amplitude: u.amplitude,
            orifice_diameter: u.orifice_diameter,
            safe: true,
            qp_status: QpStatus::NotUsed,
            reason: Some(SafeReason::Timeout),
            reference: None,
            estimated_mass: None,
            estimated_flow: None,
            solve_time: None,
        })
    }
}
