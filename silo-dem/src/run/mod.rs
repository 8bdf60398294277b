//! A discharge run: the silo of a [`Scenario`] filled (from a particle file or by seeded
//! insertion), settled with the shutter closed, then discharged through the orifice, measured
//! every sample interval. A run can be stopped and resumed from a checkpoint (see
//! [`crate::io::checkpoint`]).

mod checkpoint;
pub mod fill;

use std::sync::Arc;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use silo_model::{ContactModel, EngineKind, Piston, Scenario};

use crate::backend::{
    Accounts, Engine, Law, Setup, State, WALL_BOTTOM, WALL_CYLINDER, WALL_PISTON, WALL_SHUTTER,
    WALLS, WallId,
};
use crate::error::DemError;
use crate::io::particles::read_particle_file;
use crate::physics::contact::{HertzMindlin, LinearSpringDashpot, Material};
use crate::physics::mesh::{MeshWall, TriMesh};
use crate::physics::timescale::rayleigh_time;
use crate::physics::walls::Wall;
use crate::rapier::RapierEngine;
use crate::soft_sphere::SoftSphere;

/// The walls that belong to the silo and vibrate with it.
const SILO_WALLS: [WallId; 3] = [WALL_CYLINDER, WALL_BOTTOM, WALL_SHUTTER];

/// Largest time step as a fraction of the Rayleigh time (the usual bound for Hertz contacts:
/// LIGGGHTS warns above 20%).
pub const RAYLEIGH_FRACTION: f64 = 0.2;

/// Which part of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// shutter closed, grains settling
    Settling,
    /// settling done: the next step puts the piston on the column, or opens the shutter (a
    /// checkpoint taken here can start discharges under any drive)
    Settled,
    /// shutter closed, the piston settling onto the column under its load
    Loading,
    /// shutter open
    Discharging,
    /// discharge time reached, or the silo is empty
    Done,
}

impl Phase {
    /// True before the shutter opens (settling or loading).
    pub fn before_discharge(&self) -> bool {
        matches!(self, Phase::Settling | Phase::Settled | Phase::Loading)
    }

    /// A short name for traces.
    pub fn name(&self) -> &'static str {
        match self {
            Phase::Settling => "settle",
            Phase::Settled => "settled",
            Phase::Loading => "load",
            Phase::Discharging => "discharge",
            Phase::Done => "done",
        }
    }
}

/// What the driver keeps besides the engine state (part of a checkpoint).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Driver {
    /// current phase
    pub phase: Phase,
    /// step at which the current phase began [-]
    pub phase_start: u64,
    /// grains at the start [-]
    pub total: usize,
    /// kinetic + elastic energy and running totals at the start of the phase
    pub reference: Reference,
    /// (time since discharge began \[s\], removed mass \[kg\]) at each sample of the discharge
    pub history: Vec<(f64, f64)>,
    /// the previous sample's cumulative budget, for the powers
    pub previous: Option<Budget>,
    /// mass-weighted mean height of the settled packing, 2 \<z\> (SPEC's H_fill) \[m\]
    pub settled_height: Option<f64>,
    /// mass of the grains in the silo when the shutter opened \[kg\]
    pub settled_mass: Option<f64>,
    /// the piston, once it has been put on the column
    pub piston: Option<PistonBody>,
}

/// The piston's own dynamics (a body moving along z).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PistonBody {
    /// height of its face \[m\] (lab frame)
    pub z: f64,
    /// its velocity [m/s]
    pub v: f64,
    /// its acceleration in the last step [m/s^2]
    pub a: f64,
    /// height relative to the silo (a velocity-controlled piston moves in the silo's frame) \[m\]
    pub z_rel: f64,
    /// upward force of the grains on the piston in the last step \[N\]
    pub force: f64,
    /// downward force applied to it (the servo's, or its weight) \[N\]
    pub applied: f64,
}

/// Energies at the start of a phase.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Reference {
    /// kinetic energy (translation + rotation) \[J\]
    pub kinetic: f64,
    /// elastic energy, normal \[J\]
    pub elastic_normal: f64,
    /// elastic energy, tangential \[J\]
    pub elastic_tangential: f64,
    /// running totals
    pub accounts: Accounts,
}

/// The cumulative energy budget of the grains in the simulation since the phase began \[J\]:
/// `gravity = kinetic + elastic + out + dissipated_normal + dissipated_tangential + residual`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    /// time since the discharge began \[s\]
    pub t: f64,
    /// work of gravity W_g \[J\]
    pub gravity: f64,
    /// work of the piston on the grains \[J\]
    pub piston: f64,
    /// work of the other moving walls (vibration, gate) on the grains \[J\]
    pub walls: f64,
    /// change of kinetic energy (translation + rotation) Delta K \[J\]
    pub kinetic: f64,
    /// change of the elastic energy held in contacts Delta E \[J\]
    pub elastic: f64,
    /// kinetic energy carried out by the removed grains \[J\]
    pub out: f64,
    /// dissipated by normal damping \[J\]
    pub dissipated_normal: f64,
    /// dissipated by friction (tangential work less the change of the tangential springs) \[J\]
    pub dissipated_tangential: f64,
}

impl Budget {
    /// the work put in (gravity, piston, walls) less everything it went into \[J\]
    pub fn residual(&self) -> f64 {
        self.gravity + self.piston + self.walls
            - self.kinetic
            - self.elastic
            - self.out
            - self.dissipated_normal
            - self.dissipated_tangential
    }
}

/// One measurement of the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DemSample {
    /// time since the discharge began (negative while settling) \[s\]
    pub t: f64,
    /// phase
    pub phase: Phase,
    /// grains in the silo (centre at or above the bottom) [-]
    pub in_silo: usize,
    /// grains below the bottom, still falling [-]
    pub falling: usize,
    /// grains removed below the outlet [-]
    pub removed: u64,
    /// grains re-inserted at the top [-]
    pub reinserted: u64,
    /// mass in the silo M \[kg\]
    pub mass_silo: f64,
    /// mass removed since the discharge began \[kg\]
    pub mass_out: f64,
    /// flow rate: removed mass over the last flow window [kg/s]
    pub flow_rate: f64,
    /// column height 2 \<z\> of the grains in the silo (exact for a uniform column) \[m\]
    pub height: f64,
    /// vertical velocity of the centre of mass of the grains in the silo [m/s]
    pub v_cm: f64,
    /// kinetic energy of the centre-of-mass motion of the grains in the silo \[J\]
    pub kinetic_cm: f64,
    /// translational kinetic energy of the fluctuations about v_cm \[J\]
    pub kinetic_fluct: f64,
    /// rotational kinetic energy of the grains in the silo \[J\]
    pub kinetic_rot: f64,
    /// mean pressure Tr(sigma)/3 over the column volume pi R_s^2 h, contact and kinetic parts
    /// \[Pa\]
    pub pressure: f64,
    /// inertial number I = (|v_cm| / R_s) d / sqrt(P / rho), the paper's definition [-]
    pub inertial_number: f64,
    /// cumulative energy budget of the phase
    pub budget: Budget,
    /// gravity power on the column, g sum m (-v_z) over the grains in the silo \[W\]
    pub power_gravity_column: f64,
    /// powers over the last sample interval \[W\]: gravity, piston, walls, dK/dt, out, dE/dt,
    /// dissipation
    pub powers: [f64; 7],
    /// kinetic energy carried down through the orifice plane since the discharge began \[J\]
    pub orifice_kinetic: f64,
    /// contacts (pairs and walls) [-]
    pub contacts: u64,
    /// the silo's displacement along its vibration \[m\]
    pub silo_offset: f64,
    /// the silo's velocity along its vibration [m/s]
    pub silo_velocity: f64,
    /// the orifice diameter (the gate's) \[m\]
    pub orifice_diameter: f64,
    /// height of the piston's face (NaN without a piston) \[m\]
    pub piston_z: f64,
    /// upward force of the grains on the piston \[N\]
    pub piston_force: f64,
    /// surcharge the piston's servo applies, force / (pi R_s^2) \[Pa\]
    pub surcharge: f64,
}

impl DemSample {
    /// The CSV header, units in brackets.
    pub const CSV_HEADER: [&'static str; 40] = [
        "t [s]",
        "phase",
        "in_silo [-]",
        "falling [-]",
        "removed [-]",
        "reinserted [-]",
        "mass_silo [kg]",
        "mass_out [kg]",
        "Q [kg/s]",
        "height [m]",
        "v_cm [m/s]",
        "K_cm [J]",
        "K_fluct [J]",
        "K_rot [J]",
        "P [Pa]",
        "I [-]",
        "W_g [J]",
        "W_piston [J]",
        "W_walls [J]",
        "dK [J]",
        "dE [J]",
        "E_out [J]",
        "W_D_normal [J]",
        "W_D_friction [J]",
        "residual [J]",
        "P_g_column [W]",
        "P_g [W]",
        "P_piston [W]",
        "P_walls [W]",
        "dK_dt [W]",
        "P_out [W]",
        "dE_dt [W]",
        "P_D [W]",
        "contacts [-]",
        "silo_offset [m]",
        "silo_velocity [m/s]",
        "orifice_diameter [m]",
        "piston_z [m]",
        "piston_force [N]",
        "surcharge [Pa]",
    ];

    /// The values in the order of [`Self::CSV_HEADER`].
    pub fn csv_record(&self) -> Vec<String> {
        let b = &self.budget;
        let mut v = vec![
            format!("{}", self.t),
            self.phase.name().to_string(),
            self.in_silo.to_string(),
            self.falling.to_string(),
            self.removed.to_string(),
            self.reinserted.to_string(),
        ];
        for x in [
            self.mass_silo,
            self.mass_out,
            self.flow_rate,
            self.height,
            self.v_cm,
            self.kinetic_cm,
            self.kinetic_fluct,
            self.kinetic_rot,
            self.pressure,
            self.inertial_number,
            b.gravity,
            b.piston,
            b.walls,
            b.kinetic,
            b.elastic,
            b.out,
            b.dissipated_normal,
            b.dissipated_tangential,
            b.residual(),
            self.power_gravity_column,
        ]
        .into_iter()
        .chain(self.powers)
        {
            v.push(format!("{x:.9e}"));
        }
        v.push(self.contacts.to_string());
        for x in [
            self.silo_offset,
            self.silo_velocity,
            self.orifice_diameter,
            self.piston_z,
            self.piston_force,
            self.surcharge,
        ] {
            v.push(format!("{x:.9e}"));
        }
        v
    }
}

/// Callbacks of a run; every method has a do-nothing default.
pub trait Observer: Send {
    /// Called at each sample, after the sample is recorded.
    fn sample(&mut self, _sim: &Simulation, _s: &DemSample) -> Result<(), DemError> {
        Ok(())
    }
    /// Called every few hundred steps, for progress reports.
    fn progress(&mut self, _sim: &Simulation) {}
}

/// Observers that do nothing.
impl Observer for () {}

/// A discharge run.
pub struct Simulation {
    /// the scenario
    pub scenario: Scenario,
    /// the engine (the scenario's `dem.engine`)
    pub engine: Box<dyn Engine>,
    /// the driver's state
    pub driver: Driver,
    steps: Steps,
}

/// Phase lengths and intervals in steps.
#[derive(Debug, Clone, Copy)]
struct Steps {
    settle: u64,
    settle_max: u64,
    preload: u64,
    discharge: u64,
    sample: u64,
}

fn steps_of(time: f64, dt: f64) -> u64 {
    (time / dt).round() as u64
}

impl Simulation {
    /// Builds the run: checks the scenario and the time step, places the grains, closes the
    /// shutter and computes the first forces. `threads` = 0 uses every core.
    pub fn new(scenario: Scenario, threads: usize) -> Result<Simulation, DemError> {
        scenario.validate_dem()?;
        let (pos, radius, id) = initial_grains(&scenario)?;
        let mut state = SoftSphere::initial_state(pos, radius, id, scenario.grains.density, WALLS);
        state.wall_on[WALL_PISTON] = false;
        let total = state.pos.len();
        let mut sim = Self::assemble(scenario, state, None, threads)?;
        sim.engine.prime();
        sim.driver.reference = sim.reference_now();
        sim.driver.total = total;
        Ok(sim)
    }

    /// Puts a scenario and a state together (used by [`Self::new`] and by resume).
    pub(crate) fn assemble(
        scenario: Scenario,
        state: State,
        resumed: Option<(Driver, Option<crate::rapier::Snapshot>)>,
        threads: usize,
    ) -> Result<Simulation, DemError> {
        let (driver, snapshot) = match resumed {
            Some((d, s)) => (Some(d), s),
            None => (None, None),
        };
        let mut setup = setup_of(&scenario, &state, threads)?;
        let dt = setup.dt;
        // a run resumed mid-discharge gets its gate's aperture back (the wall shapes are not
        // part of the state; the motions are)
        if let Some(d) = &driver
            && d.phase == Phase::Discharging
            && let Some(gate) = &scenario.drive.gate
            && let Wall::OrificePlate { orifice_radius, .. } = &mut setup.walls[WALL_BOTTOM]
        {
            let now = state.step.saturating_sub(d.phase_start) as f64 * dt;
            *orifice_radius = 0.5 * gate.diameter.value(now);
        }
        let engine: Box<dyn Engine> = match scenario.dem.engine {
            EngineKind::SoftSphere => {
                Box::new(
                    SoftSphere::new(setup, state).map_err(|e| DemError::Threads {
                        threads,
                        message: e.to_string(),
                    })?,
                )
            }
            EngineKind::Rapier => match snapshot {
                Some(world) => Box::new(RapierEngine::restore(&scenario, setup, state, world)?),
                None if driver.is_some() => {
                    return Err(DemError::Engine {
                        engine: "rapier",
                        message: "a rapier run resumes from a rapier checkpoint only".into(),
                    });
                }
                None => Box::new(RapierEngine::new(&scenario, setup, state)?),
            },
        };
        let d = &scenario.dem;
        let steps = Steps {
            settle: steps_of(d.settle_time, dt),
            settle_max: steps_of(d.settle_max_time, dt),
            preload: steps_of(
                scenario
                    .drive
                    .piston
                    .as_ref()
                    .map_or(0.0, |p| p.preload_time()),
                dt,
            ),
            discharge: steps_of(d.discharge_time, dt),
            sample: steps_of(d.sample_interval, dt).max(1),
        };
        let driver = driver.unwrap_or(Driver {
            phase: Phase::Settling,
            phase_start: 0,
            total: engine.state().pos.len(),
            reference: Reference::default(),
            history: Vec::new(),
            previous: None,
            settled_height: None,
            settled_mass: None,
            piston: None,
        });
        Ok(Simulation {
            scenario,
            engine,
            driver,
            steps,
        })
    }

    fn reference_now(&self) -> Reference {
        let (trans, rot) = self.engine.kinetic_energy();
        let c = &self.engine.state().contact;
        Reference {
            kinetic: trans + rot,
            elastic_normal: c.elastic_normal,
            elastic_tangential: c.elastic_tangential,
            accounts: self.engine.state().accounts,
        }
    }

    /// Simulated time since the discharge began (negative while settling) \[s\].
    pub fn time(&self) -> f64 {
        let st = self.engine.state();
        match self.driver.phase {
            Phase::Settling | Phase::Settled => {
                (st.step as f64 - (self.driver.phase_start + self.steps.settle) as f64)
                    * self.engine.dt()
            }
            Phase::Loading => {
                (st.step as f64 - (self.driver.phase_start + self.steps.preload) as f64)
                    * self.engine.dt()
            }
            _ => (st.step - self.driver.phase_start) as f64 * self.engine.dt(),
        }
    }

    /// Runs from where the run stands (a fresh one, or one resumed from a checkpoint) to the end
    /// of the discharge; `stop_after` ends early after that many steps (a checkpoint test, a
    /// control plant's sample interval).
    pub fn run(
        &mut self,
        observer: &mut dyn Observer,
        stop_after: Option<u64>,
    ) -> Result<(), DemError> {
        self.on_workers(|sim| {
            let mut taken = 0u64;
            while sim.driver.phase != Phase::Done {
                if stop_after.is_some_and(|s| taken >= s) {
                    return Ok(());
                }
                // the last step before a stop leaves the engine where the caller can see it
                let more = stop_after.is_none_or(|s| taken + 1 < s);
                sim.step_with(observer, more)?;
                taken += 1;
            }
            Ok(())
        })
    }

    /// One step with the phase logic and the measurements.
    pub fn step_once(&mut self, observer: &mut dyn Observer) -> Result<(), DemError> {
        self.step_with(observer, false)
    }

    /// One step of a loop that goes on to the end of the run (`while phase != Done`): as
    /// [`Self::step_once`], but a step after which the driver looks at nothing is fused with
    /// the next one ([`Engine::step_ahead`]; same results). Between two such steps the caller
    /// may read the phase, the time and the grain counts ([`Self::grains_in_simulation`]),
    /// and nothing else; the step that ends the phase, takes a sample or reports progress is
    /// never fused, so the observer sees the state whole.
    pub fn step_in_loop(&mut self, observer: &mut dyn Observer) -> Result<(), DemError> {
        self.step_with(observer, true)
    }

    /// [`Self::step_once`]; with `more` (another step follows at once, in a loop the caller
    /// does not look into) a step after which the driver neither looks at the engine nor
    /// changes it is fused with the next one ([`Engine::step_ahead`]).
    fn step_with(&mut self, observer: &mut dyn Observer, more: bool) -> Result<(), DemError> {
        if self.driver.phase == Phase::Settled {
            if self.scenario.drive.piston.is_some() {
                self.place_piston();
            } else {
                self.open_shutter();
            }
        }
        self.drive_before_step()?;
        let removed = if more && self.quiet_after_step() {
            self.engine.step_ahead()
        } else {
            self.engine.step()
        };
        self.drive_after_step();
        if self.scenario.dem.reinsert && !removed.is_empty() {
            self.reinsert(&removed);
        }
        let st = self.engine.state();
        let since = st.step - self.driver.phase_start;
        if st.step % 256 == 0 {
            observer.progress(self);
        }
        let at_sample = since % self.steps.sample == 0;
        let ends = self.phase_ends(since, at_sample);
        if at_sample || ends {
            if !self.engine.is_finite() {
                return Err(DemError::Unstable {
                    time: self.engine.state().time,
                    step: self.engine.state().step,
                    message: "a grain's position or velocity is not finite".into(),
                });
            }
            let s = self.sample();
            if self.driver.phase == Phase::Discharging {
                self.driver.history.push((s.t, s.mass_out));
            }
            self.driver.previous = Some(s.budget);
            observer.sample(self, &s)?;
        }
        if ends {
            match self.driver.phase {
                Phase::Settling => {
                    self.record_settled();
                    self.driver.phase = Phase::Settled;
                }
                Phase::Loading => self.open_shutter(),
                _ => self.driver.phase = Phase::Done,
            }
        }
        Ok(())
    }

    /// Whether, after the step about to be taken, the driver will go straight on to the next
    /// one without looking at the engine or changing it: no drive and no re-insertion (they
    /// move walls and grains between steps), and no progress report, sample or end of phase
    /// after this step (the tests [`Self::step_with`] makes after it, made ahead).
    fn quiet_after_step(&self) -> bool {
        let drive = &self.scenario.drive;
        if drive.piston.is_some()
            || drive.vibration.is_some()
            || drive.gate.is_some()
            || self.scenario.dem.reinsert
        {
            return false;
        }
        let step = self.engine.state().step + 1;
        let since = step - self.driver.phase_start;
        if step % 256 == 0 || since % self.steps.sample == 0 {
            return false;
        }
        // not at a sample, so an end that waits for the grains to be calm cannot come
        matches!(self.driver.phase, Phase::Settling | Phase::Discharging)
            && !self.phase_ends(since, false)
    }

    /// Whether the phase ends with the step that brings it to `since` steps (`at_sample`: a
    /// sample is taken after it, where settling may end on calm grains).
    fn phase_ends(&self, since: u64, at_sample: bool) -> bool {
        match self.driver.phase {
            Phase::Settling => {
                let threshold = self.scenario.dem.settle_kinetic_energy;
                since >= self.steps.settle_max
                    || (since >= self.steps.settle
                        && (threshold == 0.0 || (at_sample && self.calm(threshold))))
            }
            Phase::Settled => false,
            Phase::Loading => since >= self.steps.preload,
            Phase::Discharging => since >= self.steps.discharge || self.grains_in_simulation() == 0,
            Phase::Done => false,
        }
    }

    /// Whether the mean kinetic energy per grain is below `threshold` \[J\].
    fn calm(&self, threshold: f64) -> bool {
        let n = self.grains_in_simulation().max(1) as f64;
        let (kt, kr) = self.engine.kinetic_energy();
        (kt + kr) / n < threshold
    }

    /// Changes the length of the discharge (for instance of a run resumed from a settled
    /// checkpoint) \[s\].
    pub fn set_discharge_time(&mut self, time: f64) -> Result<(), DemError> {
        let mut d = self.scenario.dem.clone();
        d.discharge_time = time;
        d.validate()?;
        self.scenario.dem = d;
        self.steps.discharge = steps_of(time, self.engine.dt());
        Ok(())
    }

    /// Changes the orifice diameter (the plate's hole; the settled packing above it is kept)
    /// \[m\]. Checked like the scenario field; a rapier engine rebuilds the plate's mesh.
    pub fn set_orifice_diameter(&mut self, diameter: f64) -> Result<(), DemError> {
        if let Wall::Mesh { .. } = self.engine.walls()[WALL_BOTTOM] {
            return Err(DemError::Scenario(silo_model::ModelError::Invalid {
                field: "silo.orifice_diameter".into(),
                value: diameter,
                reason: "the bottom is the mesh of dem.mesh.bottom: its orifice is the mesh's"
                    .into(),
            }));
        }
        let mut scenario = self.scenario.clone();
        scenario.silo.orifice_diameter = diameter;
        scenario.validate_dem()?;
        let r_max = self
            .engine
            .state()
            .radius
            .iter()
            .copied()
            .fold(0.0, f64::max);
        let wall = bottom_wall(&scenario, r_max);
        let travel = 0.5 * (diameter - self.orifice_diameter());
        self.engine.reshape_wall(WALL_BOTTOM, wall, travel)?;
        self.scenario = scenario;
        if let Some(soft) = self.engine.as_soft_sphere_mut() {
            // the plate's contact histories start again, and the lists see the new rim
            let on = soft.state.wall_on[WALL_BOTTOM];
            soft.set_wall(WALL_BOTTOM, on);
            soft.state.dirty = true;
        }
        Ok(())
    }

    /// Changes the Verlet skin (a performance setting; the lists are rebuilt) \[m\]. Rapier has
    /// no Verlet list (its broad phase is its own): there only the scenario changes.
    pub fn set_skin(&mut self, skin: f64) -> Result<(), DemError> {
        let mut scenario = self.scenario.clone();
        scenario.dem.skin = skin;
        scenario.validate_dem()?;
        self.scenario = scenario;
        if let Some(soft) = self.engine.as_soft_sphere_mut() {
            soft.setup.skin = skin;
            soft.state.dirty = true;
        }
        Ok(())
    }

    /// Runs `f` on the engine's worker threads (on this thread if it has none), the other
    /// workers waiting for the passes of the steps it takes ([`crate::backend::Threads`]).
    /// Outside, every pass wakes the workers and then this thread again, which on a shared
    /// machine costs a fifth of a two-thread step. Results do not depend on it.
    pub fn on_workers<R: Send>(&mut self, f: impl FnOnce(&mut Simulation) -> R + Send) -> R {
        match self.engine.workers() {
            Some(w) => {
                let (mut f, mut out) = (Some(f), None);
                w.run_dyn(&mut || out = f.take().map(|f| f(self)));
                out.expect("the workers ran it")
            }
            None => f(self),
        }
    }

    /// Runs the settling phase to its end (phase [`Phase::Settled`]: the shutter still closed).
    pub fn settle(&mut self, observer: &mut dyn Observer) -> Result<(), DemError> {
        self.on_workers(|sim| {
            while sim.driver.phase == Phase::Settling {
                // the phase ends only after a step that is not fused
                sim.step_with(observer, true)?;
            }
            Ok(())
        })
    }

    /// Lets a settled packing rest for `time` \[s\] with the shutter shut and no drive, before
    /// the discharge: the time line of a run under a piston, which loads the column for its
    /// preload time before the orifice opens, for an undriven run compared with it. The
    /// discharge's time origin stays the opening. Only in phase [`Phase::Settled`].
    pub fn rest(&mut self, time: f64) -> Result<(), DemError> {
        if !(time.is_finite() && time >= 0.0) {
            return Err(DemError::Scenario(silo_model::ModelError::Invalid {
                field: "rest time".into(),
                value: time,
                reason: "must be a finite number of seconds >= 0".into(),
            }));
        }
        if self.driver.phase != Phase::Settled {
            return Err(DemError::Engine {
                engine: self.engine.kind().name(),
                message: format!(
                    "a packing rests only once settled, not in phase `{}`",
                    self.driver.phase.name()
                ),
            });
        }
        let steps = steps_of(time, self.engine.dt());
        self.on_workers(|sim| {
            for s in 0..steps {
                // nothing looks at the engine until the rest is over
                if s + 1 < steps {
                    sim.engine.step_ahead();
                } else {
                    sim.engine.step();
                }
            }
        });
        if !self.engine.is_finite() {
            return Err(DemError::Unstable {
                time: self.engine.state().time,
                step: self.engine.state().step,
                message: "a grain's position or velocity is not finite after resting".into(),
            });
        }
        Ok(())
    }

    /// Records the packing's height and mass (for its bulk density).
    fn record_settled(&mut self) {
        self.driver.settled_height = Some(self.column_height());
        self.driver.settled_mass = Some(self.mass_in_silo());
    }

    /// Mass of the grains in the silo (centre at or above the bottom) \[kg\].
    pub fn mass_in_silo(&self) -> f64 {
        let st = self.engine.state();
        let bottom = self.engine.bottom_z();
        (0..st.pos.len())
            .filter(|&i| st.alive[i] && st.pos[i].z >= bottom)
            .map(|i| st.mass[i])
            .sum()
    }

    /// Opens the shutter: the discharge begins now.
    pub fn open_shutter(&mut self) {
        self.record_settled();
        self.engine.set_wall(WALL_SHUTTER, false);
        // the loads on the mesh walls are averaged over the discharge
        if let Some(soft) = self.engine.as_soft_sphere_mut() {
            soft.reset_mesh_loads();
        }
        self.driver.phase = Phase::Discharging;
        self.driver.phase_start = self.engine.state().step;
        self.driver.reference = self.reference_now();
        self.driver.history.clear();
        self.driver.history.push((0.0, 0.0));
        self.driver.previous = None;
    }

    /// 2 \<z\> over the grains in the silo \[m\].
    pub fn column_height(&self) -> f64 {
        let st = self.engine.state();
        let bottom = self.engine.bottom_z();
        let (mut mz, mut m) = (0.0, 0.0);
        for i in 0..st.pos.len() {
            if st.alive[i] && st.pos[i].z >= bottom {
                mz += st.mass[i] * (st.pos[i].z - bottom);
                m += st.mass[i];
            }
        }
        if m > 0.0 { 2.0 * mz / m } else { 0.0 }
    }

    /// Re-inserts removed grains at rest above the column, at seeded random places that do not
    /// overlap any grain.
    fn reinsert(&mut self, removed: &[usize]) {
        let r_s = self.scenario.silo.radius;
        let st = self.engine.state();
        let top = (0..st.pos.len())
            .filter(|&i| st.alive[i])
            .map(|i| st.pos[i].z + st.radius[i])
            .fold(0.0f64, f64::max);
        for &i in removed {
            let count = self.engine.state().accounts.reinserted;
            let mut rng = ChaCha8Rng::seed_from_u64(self.scenario.dem.seed);
            rng.set_stream(count + 1);
            let r = self.engine.state().radius[i];
            let reach = r_s - r * 1.01;
            let mut placed = None;
            for attempt in 0..200 {
                let z = top + r * (1.5 + 2.0 * (attempt / 50) as f64);
                let (x, y) = loop {
                    let x = reach * (2.0 * rng.random::<f64>() - 1.0);
                    let y = reach * (2.0 * rng.random::<f64>() - 1.0);
                    if x * x + y * y <= reach * reach {
                        break (x, y);
                    }
                };
                let p = Vector3::new(x, y, z);
                let st = self.engine.state();
                let free = (0..st.pos.len()).all(|j| {
                    !st.alive[j]
                        || st.pos[j].z < z - 3.0 * r
                        || (st.pos[j] - p).norm() > st.radius[j] + r
                });
                if free {
                    placed = Some(p);
                    break;
                }
            }
            if let Some(p) = placed {
                self.engine.revive(i, p);
            }
        }
    }

    /// The measurement now.
    pub fn sample(&self) -> DemSample {
        let st = self.engine.state();
        let bottom = self.engine.bottom_z();
        let g = self.scenario.gravity;
        let (mut n_silo, mut n_fall) = (0usize, 0usize);
        let (mut m, mut mz, mut p) = (0.0, 0.0, Vector3::zeros());
        let (mut k_trans, mut k_rot) = (0.0, 0.0);
        for i in 0..st.pos.len() {
            if !st.alive[i] {
                continue;
            }
            if st.pos[i].z < bottom {
                n_fall += 1;
                continue;
            }
            n_silo += 1;
            let mi = st.mass[i];
            m += mi;
            mz += mi * (st.pos[i].z - bottom);
            p += st.vel[i] * mi;
            k_trans += 0.5 * mi * st.vel[i].norm_squared();
            k_rot += 0.2 * mi * st.radius[i] * st.radius[i] * st.omega[i].norm_squared();
        }
        let v_cm = if m > 0.0 { p / m } else { Vector3::zeros() };
        let k_cm = 0.5 * m * v_cm.norm_squared();
        let height = if m > 0.0 { 2.0 * mz / m } else { 0.0 };
        let volume = self.scenario.silo.section_area() * height;
        // Tr(sigma) V = sum f_n l + sum m |v - v_cm|^2
        let kinetic_trace = 2.0 * (k_trans - k_cm);
        let pressure = if volume > 0.0 {
            (st.contact.virial_silo + kinetic_trace) / (3.0 * volume)
        } else {
            0.0
        };
        let inertial_number = if pressure > 0.0 {
            silo_model::rheology::inertial_number(
                v_cm.z.abs(),
                self.scenario.silo.radius,
                self.scenario.grains.diameter,
                pressure,
                self.scenario.grains.density,
            )
        } else {
            0.0
        };

        let (kt_all, kr_all) = self.engine.kinetic_energy();
        let r = &self.driver.reference;
        let a = &st.accounts;
        let c = &st.contact;
        let t = self.time();
        let work = |w: usize| a.wall_work[w] - r.accounts.wall_work[w];
        let budget = Budget {
            t,
            gravity: a.gravity_work - r.accounts.gravity_work,
            piston: work(WALL_PISTON),
            walls: SILO_WALLS.iter().map(|&w| work(w)).sum(),
            kinetic: kt_all + kr_all - r.kinetic,
            elastic: c.elastic_normal + c.elastic_tangential
                - r.elastic_normal
                - r.elastic_tangential,
            out: a.removed_kinetic - r.accounts.removed_kinetic,
            dissipated_normal: a.normal_damping - r.accounts.normal_damping,
            dissipated_tangential: a.tangential_work
                - r.accounts.tangential_work
                - (c.elastic_tangential - r.elastic_tangential),
        };
        let powers = match &self.driver.previous {
            Some(prev) if t > prev.t => {
                let dt = t - prev.t;
                [
                    (budget.gravity - prev.gravity) / dt,
                    (budget.piston - prev.piston) / dt,
                    (budget.walls - prev.walls) / dt,
                    (budget.kinetic - prev.kinetic) / dt,
                    (budget.out - prev.out) / dt,
                    (budget.elastic - prev.elastic) / dt,
                    (budget.dissipated_normal + budget.dissipated_tangential
                        - prev.dissipated_normal
                        - prev.dissipated_tangential)
                        / dt,
                ]
            }
            _ => [0.0; 7],
        };
        let mass_out = a.removed_mass - r.accounts.removed_mass;
        let flow_rate = self.flow_rate(t, mass_out);
        DemSample {
            t,
            phase: self.driver.phase,
            in_silo: n_silo,
            falling: n_fall,
            removed: a.removed,
            reinserted: a.reinserted,
            mass_silo: m,
            mass_out: if self.driver.phase.before_discharge() {
                0.0
            } else {
                mass_out
            },
            flow_rate,
            height,
            v_cm: v_cm.z,
            kinetic_cm: k_cm,
            kinetic_fluct: k_trans - k_cm,
            kinetic_rot: k_rot,
            pressure,
            inertial_number,
            budget,
            power_gravity_column: -g * p.z,
            powers,
            orifice_kinetic: a.orifice_kinetic - r.accounts.orifice_kinetic,
            contacts: c.contacts,
            silo_offset: self.engine.state().wall_motion[WALL_CYLINDER]
                .offset
                .iter()
                .sum(),
            silo_velocity: self.engine.state().wall_motion[WALL_CYLINDER]
                .velocity
                .iter()
                .sum(),
            orifice_diameter: self.orifice_diameter(),
            piston_z: self.driver.piston.map_or(f64::NAN, |p| p.z),
            piston_force: self.driver.piston.map_or(0.0, |p| p.force),
            surcharge: match (&self.scenario.drive.piston, self.driver.piston) {
                (Some(Piston::Force { .. }), Some(p)) => {
                    p.applied / self.scenario.silo.section_area()
                }
                _ => 0.0,
            },
        }
    }

    /// The orifice diameter now (the gate's, or the silo's) \[m\].
    pub fn orifice_diameter(&self) -> f64 {
        match self.engine.walls()[WALL_BOTTOM] {
            Wall::OrificePlate { orifice_radius, .. } => 2.0 * orifice_radius,
            Wall::Cone { r_bottom, .. } => 2.0 * r_bottom,
            _ => self.scenario.silo.orifice_diameter,
        }
    }

    /// Puts the piston on the column (its face at the top of the highest grain, at rest) and
    /// starts the loading phase.
    fn place_piston(&mut self) {
        let st = self.engine.state();
        let top = (0..st.pos.len())
            .filter(|&i| st.alive[i])
            .map(|i| st.pos[i].z + st.radius[i])
            .fold(0.0f64, f64::max);
        self.driver.piston = Some(PistonBody {
            z: top,
            z_rel: top,
            ..PistonBody::default()
        });
        self.engine.set_wall(WALL_PISTON, true);
        self.engine.move_wall(
            WALL_PISTON,
            Vector3::new(0.0, 0.0, top),
            Vector3::zeros(),
            0.0,
        );
        self.driver.phase = Phase::Loading;
        self.driver.phase_start = self.engine.state().step;
        self.driver.reference = self.reference_now();
        self.driver.previous = None;
        if self.steps.preload == 0 {
            self.open_shutter();
        }
    }

    /// Sets every moving wall for the step about to be taken (its positions are those at the
    /// end of the step): the silo's vibration, the gate's rim, and the first half of the
    /// piston's velocity-Verlet step.
    fn drive_before_step(&mut self) -> Result<(), DemError> {
        let dt = self.engine.dt();
        let discharging = self.driver.phase == Phase::Discharging;
        let t = self.time() + dt;
        let drive = &self.scenario.drive;
        let (s, u) = if discharging && drive.vibration.is_some() {
            let (s, u, _) = drive.silo_motion(t);
            (Vector3::from(s), Vector3::from(u))
        } else {
            (Vector3::zeros(), Vector3::zeros())
        };
        if drive.vibration.is_some() {
            for w in SILO_WALLS {
                self.engine.move_wall(w, s, u, 0.0);
            }
        }
        if discharging && let Some(gate) = &drive.gate {
            let d = gate.diameter.value(t);
            let rate = gate.diameter.rate(t);
            if let Wall::OrificePlate {
                z,
                orifice_radius,
                outer_radius,
            } = self.engine.walls()[WALL_BOTTOM]
            {
                let r = 0.5 * d;
                if r != orifice_radius {
                    self.engine.reshape_wall(
                        WALL_BOTTOM,
                        Wall::OrificePlate {
                            z,
                            orifice_radius: r,
                            outer_radius,
                        },
                        r - orifice_radius,
                    )?;
                }
                self.engine.move_wall(WALL_BOTTOM, s, u, 0.5 * rate);
            }
        }
        let Some(mut p) = self.driver.piston else {
            return Ok(());
        };
        match (drive.piston.as_ref(), discharging) {
            (Some(Piston::Velocity { speed, .. }), true) => {
                let v_rel = -speed.value(t);
                p.z_rel += v_rel * dt;
                p.z = p.z_rel + s.z;
                p.v = v_rel + u.z;
                p.a = 0.0;
            }
            _ => {
                // velocity Verlet: half kick, drift
                p.v += 0.5 * dt * p.a;
                p.z += p.v * dt;
                p.z_rel = p.z - s.z;
            }
        }
        // the velocity at the end of the step, as the grains' powers use theirs
        let v_end = p.v + 0.5 * dt * p.a;
        self.engine.move_wall(
            WALL_PISTON,
            Vector3::new(s.x, s.y, p.z),
            Vector3::new(u.x, u.y, v_end),
            0.0,
        );
        self.driver.piston = Some(p);
        Ok(())
    }

    /// The second half of the piston's step: the grains' force on it, the servo's (or its
    /// weight), its acceleration.
    fn drive_after_step(&mut self) {
        let Some(mut p) = self.driver.piston else {
            return;
        };
        let dt = self.engine.dt();
        let drive = &self.scenario.drive;
        let Some(piston) = drive.piston.as_ref() else {
            return;
        };
        p.force = -self.engine.state().contact.walls.force[WALL_PISTON].z;
        let discharging = self.driver.phase == Phase::Discharging;
        let t = if discharging { self.time() } else { 0.0 };
        let m_p = piston.mass();
        match piston {
            Piston::Force { pressure, .. } => {
                p.applied = pressure.value(t) * self.scenario.silo.section_area();
                p.a = (p.force - p.applied) / m_p;
                p.v += 0.5 * dt * p.a;
            }
            Piston::Velocity { .. } if !discharging => {
                p.applied = m_p * self.scenario.gravity;
                p.a = (p.force - p.applied) / m_p;
                p.v += 0.5 * dt * p.a;
            }
            Piston::Velocity { .. } => {
                p.applied = p.force;
            }
        }
        self.driver.piston = Some(p);
    }

    /// Removed mass over the last flow window, from the sample history [kg/s].
    fn flow_rate(&self, t: f64, mass_out: f64) -> f64 {
        if self.driver.phase.before_discharge() {
            return 0.0;
        }
        let window = self.scenario.dem.flow_window;
        let h = &self.driver.history;
        // the latest recorded sample at or before t - window, else the start
        let from = h
            .iter()
            .rev()
            .find(|(ts, _)| *ts <= t - window + 1e-12)
            .or(h.first());
        match from {
            Some(&(t0, m0)) if t > t0 => (mass_out - m0) / (t - t0),
            _ => 0.0,
        }
    }

    /// Least-squares slope of the removed mass over the samples with `t0 <= t <= t1` [kg/s]
    /// (SPEC's Q over [0.1, 0.5] s).
    pub fn flow_rate_between(&self, t0: f64, t1: f64) -> Option<f64> {
        let pts: Vec<(f64, f64)> = self
            .driver
            .history
            .iter()
            .copied()
            .filter(|(t, _)| *t >= t0 - 1e-9 && *t <= t1 + 1e-9)
            .collect();
        if pts.len() < 3 {
            return None;
        }
        let n = pts.len() as f64;
        let mt = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let mm = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let sxy: f64 = pts.iter().map(|p| (p.0 - mt) * (p.1 - mm)).sum();
        let sxx: f64 = pts.iter().map(|p| (p.0 - mt).powi(2)).sum();
        Some(sxy / sxx)
    }

    /// Bulk density of the settled packing M / (pi R_s^2 2 \<z\>) [kg/m^3] (SPEC's
    /// N m_p / (pi R_s^2 H_fill), with the grains' own masses), once settling is done (under a
    /// piston: as loaded, when the shutter opened).
    pub fn settled_bulk_density(&self) -> Option<f64> {
        let h = self.driver.settled_height?;
        let mass = self.driver.settled_mass?;
        Some(mass / (self.scenario.silo.section_area() * h))
    }

    /// The walls made of meshes: (wall index, name, mesh index) for the cylinder and the
    /// bottom where `dem.mesh` replaced them.
    pub fn mesh_walls(&self) -> Vec<(usize, &'static str, usize)> {
        [(WALL_CYLINDER, "cylinder"), (WALL_BOTTOM, "bottom")]
            .into_iter()
            .filter_map(|(w, name)| match self.engine.walls()[w] {
                Wall::Mesh { index } => Some((w, name, index)),
                _ => None,
            })
            .collect()
    }

    /// Writes each mesh wall, where it stands now, with the loads of the grains on its
    /// triangles averaged since the shutter opened (force \[N\], pressure and shear stress \[Pa\]),
    /// as `<dir>/wall_<name>.vtp`; returns the files written. Soft-sphere engine only: rapier
    /// does not measure the loads per triangle, and nothing is written on it.
    pub fn write_mesh_walls(
        &self,
        dir: impl AsRef<std::path::Path>,
    ) -> Result<Vec<std::path::PathBuf>, DemError> {
        let mut out = Vec::new();
        let Some(soft) = self.engine.as_soft_sphere() else {
            return Ok(out);
        };
        for (w, name, m) in self.mesh_walls() {
            let path = dir.as_ref().join(format!("wall_{name}.vtp"));
            let Some(loads) = soft.mesh_loads(m) else {
                continue;
            };
            crate::io::vtk::write_mesh(
                &path,
                &soft.setup.meshes[m].mesh,
                &soft.state.wall_motion[w].offset,
                &loads.mean_force(),
            )?;
            out.push(path);
        }
        Ok(out)
    }

    /// The measurements the engine cannot make exactly (none on the soft-sphere engine): the
    /// columns concerned are NaN (not measured) or to be read as unreliable.
    pub fn caveats(&self) -> &'static [crate::backend::Caveat] {
        self.engine.caveats()
    }

    /// Number of grains at the start.
    pub fn total_grains(&self) -> usize {
        self.driver.total
    }

    /// Grains in the simulation now (in the silo or falling): the start, less those removed,
    /// plus those re-inserted. Counted from the accounts, without a pass over the grains.
    pub fn grains_in_simulation(&self) -> usize {
        let a = &self.engine.state().accounts;
        (self.driver.total as u64 + a.reinserted - a.removed) as usize
    }
}

/// The engine parameters of a scenario; checks the time step.
fn setup_of(scenario: &Scenario, state: &State, threads: usize) -> Result<Setup, DemError> {
    let g = &scenario.grains;
    let d = &scenario.dem;
    let material = Material {
        youngs_modulus: g.youngs_modulus,
        poisson_ratio: g.poisson_ratio,
        restitution: g.restitution,
        friction: g.friction,
    };
    let r_min = state
        .radius
        .iter()
        .copied()
        .fold(0.5 * g.diameter, f64::min);
    let (law, limit, reason) = match d.contact {
        ContactModel::HertzMindlin => {
            let t_r = rayleigh_time(r_min, g.density, g.youngs_modulus, g.poisson_ratio);
            (
                Law::Hertz(HertzMindlin::new(&material)?),
                RAYLEIGH_FRACTION * t_r,
                format!("0.2 of the Rayleigh time {t_r:.4e} s of the smallest grain"),
            )
        }
        ContactModel::Linear {
            normal_stiffness,
            tangential_stiffness,
        } => {
            let m_min = g.density * 4.0 / 3.0 * std::f64::consts::PI * r_min.powi(3);
            let t_c = std::f64::consts::PI * (0.5 * m_min / normal_stiffness).sqrt();
            (
                Law::Linear(LinearSpringDashpot::new(
                    normal_stiffness,
                    tangential_stiffness,
                    &material,
                )?),
                0.1 * t_c,
                format!(
                    "0.1 of the contact duration pi sqrt(m*/k_n) = {t_c:.4e} s of the smallest pair"
                ),
            )
        }
    };
    // rapier has no contact springs to resolve: its step is bounded by its speed cap (checked
    // with the scenario)
    if d.engine == EngineKind::SoftSphere && d.time_step > limit {
        return Err(DemError::TimeStep {
            step: d.time_step,
            limit,
            reason,
        });
    }
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    };
    let r_max = state.radius.iter().copied().fold(0.0, f64::max);
    let mut meshes = Vec::new();
    let mut mesh_wall = |path: &Option<std::path::PathBuf>| -> Result<Option<Wall>, DemError> {
        let (Some(path), Some(m)) = (path, &d.mesh) else {
            return Ok(None);
        };
        let mesh = TriMesh::read_stl(path)?;
        meshes.push(Arc::new(MeshWall::new(
            mesh,
            m.coplanar_angle_deg.to_radians(),
        )));
        Ok(Some(Wall::Mesh {
            index: meshes.len() - 1,
        }))
    };
    let no_mesh = None;
    let mesh = d.mesh.as_ref();
    let cylinder = mesh_wall(mesh.map_or(&no_mesh, |m| &m.cylinder))?.unwrap_or(Wall::Cylinder {
        radius: scenario.silo.radius,
    });
    let bottom =
        mesh_wall(mesh.map_or(&no_mesh, |m| &m.bottom))?.unwrap_or(bottom_wall(scenario, r_max));
    Ok(Setup {
        dt: d.time_step,
        gravity: Vector3::new(0.0, 0.0, -scenario.gravity),
        law,
        walls: vec![
            cylinder,
            bottom,
            // the shutter, as LIGGGHTS' fill plug: a plane over the whole bottom
            Wall::Plane {
                point: Vector3::zeros(),
                normal: Vector3::z(),
            },
            // the piston's face, facing down, moved to its height by its motion's offset
            Wall::Plane {
                point: Vector3::zeros(),
                normal: -Vector3::z(),
            },
        ],
        meshes,
        skin: d.skin,
        bottom_z: 0.0,
        removal_z: -d.removal_depth,
        threads,
    })
}

/// Largest overlap allowed between two grains of a particle file, as a fraction of the smaller
/// diameter (a start packed tighter than this would explode on the first step).
pub const MAX_START_OVERLAP: f64 = 0.05;

/// Refuses a start where two grains overlap by more than [`MAX_START_OVERLAP`], naming both.
fn check_overlaps(pos: &[Vector3<f64>], radius: &[f64], id: &[u32]) -> Result<(), DemError> {
    let active = vec![true; pos.len()];
    let list =
        crate::soft_sphere::neighbours::NeighbourList::build(pos, radius, &active, 0.0, None, None);
    for i in 0..pos.len() {
        for &j in &list.partner[list.start[i] as usize..list.start[i + 1] as usize] {
            let j = j as usize;
            let overlap = radius[i] + radius[j] - (pos[i] - pos[j]).norm();
            let limit = MAX_START_OVERLAP * 2.0 * radius[i].min(radius[j]);
            if overlap > limit {
                return Err(DemError::Grain {
                    id: id[i] as u64,
                    message: format!(
                        "overlaps grain {} by {overlap:.3e} m (more than {} of the smaller diameter)",
                        id[j], MAX_START_OVERLAP
                    ),
                });
            }
        }
    }
    Ok(())
}

/// The bottom of the silo: the flat plate with the orifice, or the hopper's cone.
fn bottom_wall(scenario: &Scenario, r_max: f64) -> Wall {
    let silo = &scenario.silo;
    match &silo.hopper {
        None => Wall::OrificePlate {
            z: 0.0,
            orifice_radius: 0.5 * scenario.drive.orifice_diameter(0.0, silo.orifice_diameter),
            outer_radius: silo.radius + 2.0 * r_max,
        },
        Some(h) => Wall::Cone {
            r_bottom: 0.5 * silo.orifice_diameter,
            r_top: silo.radius,
            height: h.height(silo.radius, silo.orifice_diameter),
        },
    }
}

/// Centres \[m\], radii \[m\] and ids of the starting grains.
type InitialGrains = (Vec<Vector3<f64>>, Vec<f64>, Vec<u32>);

/// Grains of the start: from the particle file, or inserted on a seeded lattice.
fn initial_grains(scenario: &Scenario) -> Result<InitialGrains, DemError> {
    let r_s = scenario.silo.radius;
    let d = &scenario.dem;
    let d_max = scenario.grains.diameter * (1.0 + d.size_spread);
    let cone = scenario
        .silo
        .hopper
        .is_some()
        .then(|| bottom_wall(scenario, 0.5 * d_max));
    if let Some(path) = &d.particle_file {
        let grains = read_particle_file(path)?;
        let mut pos = Vec::with_capacity(grains.len());
        let mut radius = Vec::with_capacity(grains.len());
        let mut id = Vec::with_capacity(grains.len());
        let d_orifice = scenario.silo.orifice_diameter;
        for g in &grains {
            let r = 0.5 * g.diameter;
            let p = g.position;
            let rho = (p.x * p.x + p.y * p.y).sqrt();
            let bad = |message: String| DemError::Grain { id: g.id, message };
            if rho + r > r_s {
                return Err(bad(format!(
                    "reaches r = {} m, outside the silo (silo.radius = {r_s} m)",
                    rho + r
                )));
            }
            if p.z - r < 0.0 {
                return Err(bad(format!(
                    "its bottom z = {} m is below the floor",
                    p.z - r
                )));
            }
            if g.diameter >= d_orifice {
                return Err(bad(format!(
                    "d = {} m does not pass the orifice (silo.orifice_diameter = {d_orifice} m)",
                    g.diameter
                )));
            }
            if g.id > u32::MAX as u64 {
                return Err(bad("ids must fit in 32 bits".into()));
            }
            pos.push(p);
            radius.push(r);
            id.push(g.id as u32);
        }
        check_overlaps(&pos, &radius, &id)?;
        return Ok((pos, radius, id));
    }
    let n = d.grains.unwrap_or_else(|| {
        let m = scenario.fill.bulk_density * scenario.silo.section_area() * scenario.fill.height;
        (m / scenario.grains.grain_mass()).round().max(1.0) as usize
    });
    let (pos, radius) = crate::run::fill::lattice(
        n,
        r_s,
        scenario.grains.diameter,
        d.size_spread,
        d.seed,
        cone.as_ref(),
    );
    let id = (0..n as u32).collect();
    Ok((pos, radius, id))
}
