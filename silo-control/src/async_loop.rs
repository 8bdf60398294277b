//! The closed loop on tokio: the controller and the plant as two tasks connected by channels,
//! with a sample clock.
//!
//! ```text
//!              readings (mpsc): sample k, the load cell's Measurement
//!   plant task ------------------------------------------------> controller task
//!       ^                                                              |
//!       +---------- decisions (mpsc): sample k, the StepResult --------+
//! ```
//!
//! Sample k runs as in [`crate::closed_loop::run_loop`], which is the reference: the plant task
//! sends the reading delivered at t_k = k dt; the controller task reads the reference over its
//! horizon at `t_k + (i + 1/2) dt`, steps and sends its decision; the plant task applies the
//! decision's input, advances one sample and records it. So for a deterministic plant the
//! asynchronous loop gives the same [`LoopTrace`] as the synchronous one, sample by sample,
//! whatever the [`Pacing`] (only the timings differ).
//!
//! The plant's calls (`read`, `apply`, `advance`) run on tokio's blocking pool
//! ([`tokio::task::spawn_blocking`]): a DEM plant computes for a long time and a
//! [`crate::TcpPlant`] blocks on its socket, and neither may hold up the runtime's workers. So
//! the plant must be `Send` (every plant of the workspace is); the controller's step (well under
//! a millisecond) runs in its own task. Both are handed back at the end of the run.
//!
//! **Pacing.** [`Pacing::AsFastAsPossible`] is the simulation mode: nothing sleeps, the plant
//! advances as soon as it holds the sample's input. [`Pacing::WallClock`] paces a simulated rig
//! by a sample clock (`tokio::time::interval` of dt): the plant advances, and delivers its next
//! reading, when the clock ticks at the end of the sample. A decision that arrives after that
//! tick is an overrun ([`AsyncRun::overruns`]): the plant still applies it, then advances at
//! once, and the clock carries on one period after that tick (tokio's
//! [`MissedTickBehavior::Delay`]). A rig behind a [`crate::TcpPlant`] keeps its own time, so
//! for one the loop can run as fast as possible: each `advance` waits for the rig's reading.
//!
//! An error of either side ends the run with that error (the controller's first when both
//! fail); nothing panics.

use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use tokio::time::{self, MissedTickBehavior};

use crate::closed_loop::LoopTrace;
use crate::error::{ControlError, Result, require_positive};
use crate::plant::{Measurement, Plant};
use crate::{Controller, StepResult};

/// How the asynchronous loop keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pacing {
    /// simulation: no sleeping, the plant advances as soon as it holds the sample's input
    #[default]
    AsFastAsPossible,
    /// a simulated rig: the plant advances when the sample clock ticks, every dt of wall-clock
    /// time
    WallClock,
}

/// What an asynchronous run hands back.
pub struct AsyncRun<C, P> {
    /// the record of the run, as [`crate::run_loop`] makes it
    pub trace: LoopTrace,
    /// the controller, in the state the run left it
    pub controller: C,
    /// the plant, in the state the run left it
    pub plant: P,
    /// samples whose decision arrived after the clock's tick that ended them
    /// ([`Pacing::WallClock`] only; 0 otherwise) [-]
    pub overruns: usize,
    /// wall-clock time of the run \[s\]
    pub wall_time: Duration,
}

impl<C, P> std::fmt::Debug for AsyncRun<C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AsyncRun")
            .field("samples", &self.trace.len())
            .field("overruns", &self.overruns)
            .field("wall_time", &self.wall_time)
            .finish_non_exhaustive()
    }
}

/// A reading for sample k, from the plant task to the controller task.
struct Reading {
    k: usize,
    measurement: Measurement,
}

/// The controller's decision for sample k, from the controller task to the plant task.
struct Decision {
    k: usize,
    /// the reference for the sample, `reference(t_k + dt / 2)` [kg/s]
    reference: f64,
    result: StepResult,
}

/// Runs `samples` samples of `controller` on `plant`, tracking `reference(t)` [kg/s], the
/// controller and the plant as two tokio tasks (see the module's notes), and calls `observe`
/// with each step's result in the controller task. Must be called within a tokio runtime (a
/// current-thread one will do).
pub async fn run_async<C, P, R, O>(
    controller: C,
    plant: P,
    reference: R,
    samples: usize,
    pacing: Pacing,
    observe: O,
) -> Result<AsyncRun<C, P>>
where
    C: Controller + Send + 'static,
    P: Plant + Send + 'static,
    R: Fn(f64) -> f64 + Send + 'static,
    O: FnMut(usize, &StepResult) + Send + 'static,
{
    let dt = controller.sample_period();
    require_positive("sample_period", dt)?;
    let start = Instant::now();
    let (to_controller, readings) = mpsc::channel::<Reading>(1);
    let (to_plant, decisions) = mpsc::channel::<Decision>(1);
    let controller_task = tokio::spawn(controller_loop(
        controller, reference, observe, readings, to_plant,
    ));
    let plant_task = tokio::spawn(plant_loop(
        plant,
        dt,
        samples,
        pacing,
        to_controller,
        decisions,
    ));
    let (c, p) = tokio::join!(controller_task, plant_task);
    let task = |side: &str, e: tokio::task::JoinError| {
        ControlError::Loop(format!("the {side} task failed: {e}"))
    };
    let controller = c.map_err(|e| task("controller", e))??;
    let (plant, trace, overruns) = p.map_err(|e| task("plant", e))??;
    Ok(AsyncRun {
        trace,
        controller,
        plant,
        overruns,
        wall_time: start.elapsed(),
    })
}

/// The controller task: a decision for every reading, until the plant task hangs up.
async fn controller_loop<C, R, O>(
    mut controller: C,
    reference: R,
    mut observe: O,
    mut readings: mpsc::Receiver<Reading>,
    to_plant: mpsc::Sender<Decision>,
) -> Result<C>
where
    C: Controller + Send + 'static,
    R: Fn(f64) -> f64 + Send + 'static,
    O: FnMut(usize, &StepResult) + Send + 'static,
{
    let dt = controller.sample_period();
    let mut window = vec![0.0; controller.horizon().max(1)];
    while let Some(Reading { k, measurement }) = readings.recv().await {
        let t = k as f64 * dt;
        for (i, r) in window.iter_mut().enumerate() {
            *r = reference(t + (i as f64 + 0.5) * dt);
        }
        let result = controller.step(&measurement, &window)?;
        observe(k, &result);
        let decision = Decision {
            k,
            reference: window[0],
            result,
        };
        if to_plant.send(decision).await.is_err() {
            break;
        }
    }
    Ok(controller)
}

/// Runs `f` on the plant on tokio's blocking pool and hands the plant back with the result.
async fn on_plant<P, T>(
    mut plant: P,
    f: impl FnOnce(&mut P) -> T + Send + 'static,
) -> Result<(P, T)>
where
    P: Plant + Send + 'static,
    T: Send + 'static,
{
    tokio::task::spawn_blocking(move || {
        let out = f(&mut plant);
        (plant, out)
    })
    .await
    .map_err(|e| ControlError::Loop(format!("a plant call failed: {e}")))
}

/// The plant task: the first reading, then per sample the decision applied, the plant advanced
/// (at the clock's tick when paced) and the sample recorded.
async fn plant_loop<P>(
    plant: P,
    dt: f64,
    samples: usize,
    pacing: Pacing,
    to_controller: mpsc::Sender<Reading>,
    mut decisions: mpsc::Receiver<Decision>,
) -> Result<(P, LoopTrace, usize)>
where
    P: Plant + Send + 'static,
{
    let mut trace = LoopTrace {
        sample_period: dt,
        ..LoopTrace::default()
    };
    let (mut plant, first) = on_plant(plant, |p| p.read()).await?;
    let mut measurement = first?;
    let mut clock = match pacing {
        Pacing::AsFastAsPossible => None,
        Pacing::WallClock => {
            let mut clock = time::interval(Duration::from_secs_f64(dt));
            clock.set_missed_tick_behavior(MissedTickBehavior::Delay);
            // the first tick completes at once: the start of sample 0
            clock.tick().await;
            Some(clock)
        }
    };
    let period = Duration::from_secs_f64(dt);
    let mut due = time::Instant::now() + period;
    let mut overruns = 0;
    for k in 0..samples {
        // a closed channel means the controller task ended: it holds the reason
        if to_controller
            .send(Reading { k, measurement })
            .await
            .is_err()
        {
            break;
        }
        let Some(decision) = decisions.recv().await else {
            break;
        };
        debug_assert_eq!(decision.k, k);
        if clock.is_some() && time::Instant::now() > due {
            overruns += 1;
        }
        let input = decision.result.input;
        let (p, ()) = on_plant(plant, move |p| p.apply(input)).await?;
        plant = p;
        if let Some(clock) = &mut clock {
            clock.tick().await;
            due = time::Instant::now() + period;
        }
        let (p, next) = on_plant(plant, move |p| {
            let m = p.advance(dt);
            (m, p.truth())
        })
        .await?;
        plant = p;
        let (next, truth) = next;
        measurement = next?;
        trace.record(k as f64 * dt, decision.reference, &decision.result, truth);
    }
    // the violations of every input the plant applied
    trace.violations = plant.violations();
    Ok((plant, trace, overruns))
}
