//! The [`Engine`] trait: what the driver ([`crate::Simulation`]) asks of an engine, so that one
//! scenario runs on the soft-sphere engine ([`SoftSphere`]) or on rapier
//! ([`crate::rapier::RapierEngine`]) with the same phases and measurements.
//!
//! Every engine reports its grains, wall switches, wall motions and running totals in a
//! [`State`] (the soft-sphere engine's own state; rapier keeps one as a mirror of its bodies,
//! with the soft-sphere-only parts, the Verlet list and the wall histories, left empty). What an
//! engine cannot measure it says in [`Engine::caveats`], and the driver reports such values as
//! NaN (not measured) or flags them (unreliable) instead of passing them off as measured.

use nalgebra::Vector3;
use silo_model::EngineKind;

use crate::error::DemError;
use crate::physics::walls::Wall;
use crate::soft_sphere::{Removed, SoftSphere, State};

/// How far a measurement of an engine can be trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quality {
    /// computed from quantities the engine does not have an exact counterpart of (rapier's
    /// contact impulses for forces, for instance): reported, but not comparable with the
    /// soft-sphere engine's
    Unreliable,
    /// not defined on this engine: reported as NaN
    NotMeasured,
}

impl Quality {
    /// A short name for summaries.
    pub fn name(&self) -> &'static str {
        match self {
            Quality::Unreliable => "unreliable",
            Quality::NotMeasured => "not_measured",
        }
    }
}

/// A measurement an engine cannot make exactly: the CSV columns it concerns, how far they can be
/// trusted and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caveat {
    /// the columns of [`crate::DemSample::CSV_HEADER`] concerned
    pub columns: &'static [&'static str],
    /// how far they can be trusted
    pub quality: Quality,
    /// why
    pub reason: &'static str,
}

/// What the driver needs of an engine. Indices `i` are positions in [`State`]'s arrays; they are
/// valid until the next [`Engine::step`] (the soft-sphere engine renumbers its grains when it
/// drops removed ones).
pub trait Engine: Send + Sync {
    /// Which engine this is.
    fn kind(&self) -> EngineKind;
    /// The grains (centres \[m\], velocities [m/s], angular velocities [rad/s], radii \[m\],
    /// masses \[kg\], ids, alive), the walls' switches and motions, the step count and time, the
    /// running accounts and what the last contact pass measured.
    fn state(&self) -> &State;
    /// Time step \[s\].
    fn dt(&self) -> f64;
    /// The walls' rest shapes, in the order of [`crate::run::WALLS`].
    fn walls(&self) -> &[Wall];
    /// Height of the orifice plane \[m\].
    fn bottom_z(&self) -> f64;
    /// Computes the contacts of the start without moving anything.
    fn prime(&mut self);
    /// One time step; returns the grains removed below the outlet in it (already removed).
    fn step(&mut self) -> Removed;
    /// One time step that may also make part of the next one (see
    /// [`SoftSphere::step_ahead`]), with the same results as [`Engine::step`]. The caller
    /// must neither read nor change the engine before its next step.
    fn step_ahead(&mut self) -> Removed {
        self.step()
    }
    /// The engine's worker threads, if it has its own: a loop of steps run on them (see
    /// [`crate::Simulation::on_workers`]) keeps them waiting for each pass, instead of waking
    /// them for each one.
    fn workers(&self) -> Option<std::sync::Arc<crate::soft_sphere::team::Workers>> {
        None
    }
    /// Removes grain `i` now (its mass and kinetic energy go to the accounts).
    fn remove(&mut self, i: usize);
    /// Puts removed grain `i` back at `x` \[m\], at rest.
    fn revive(&mut self, i: usize, x: Vector3<f64>);
    /// Switches wall `w` on or off (the shutter is switched off to open the orifice).
    fn set_wall(&mut self, w: usize, on: bool);
    /// Moves wall `w` to `offset` \[m\] from its rest shape with velocity `velocity` [m/s] and
    /// radial rate `radial_rate` [m/s], for the step about to be taken.
    fn move_wall(
        &mut self,
        w: usize,
        offset: Vector3<f64>,
        velocity: Vector3<f64>,
        radial_rate: f64,
    );
    /// Gives wall `w` a new rest shape `wall` that lies `travel` \[m\] from the old one (the
    /// gate's plate with another aperture); an engine that cannot reshape that wall says so.
    fn reshape_wall(&mut self, w: usize, wall: Wall, travel: f64) -> Result<(), DemError>;
    /// Grains in the simulation [-].
    fn alive_count(&self) -> usize {
        self.state().alive.iter().filter(|a| **a).count()
    }
    /// Translational and rotational kinetic energy of the grains in the simulation \[J\].
    fn kinetic_energy(&self) -> (f64, f64);
    /// Whether every grain's state is finite.
    fn is_finite(&self) -> bool;
    /// The measurements this engine cannot make exactly (none for the soft-sphere engine).
    fn caveats(&self) -> &'static [Caveat] {
        &[]
    }
    /// The soft-sphere engine, for what only it has (checkpoints, the Verlet skin).
    fn as_soft_sphere(&self) -> Option<&SoftSphere> {
        None
    }
    /// The soft-sphere engine, mutably.
    fn as_soft_sphere_mut(&mut self) -> Option<&mut SoftSphere> {
        None
    }
    /// The rapier engine, for its checkpoint.
    fn as_rapier(&self) -> Option<&crate::rapier::RapierEngine> {
        None
    }
}

impl Engine for SoftSphere {
    fn kind(&self) -> EngineKind {
        EngineKind::SoftSphere
    }
    fn state(&self) -> &State {
        &self.state
    }
    fn dt(&self) -> f64 {
        self.setup.dt
    }
    fn walls(&self) -> &[Wall] {
        &self.setup.walls
    }
    fn bottom_z(&self) -> f64 {
        self.setup.bottom_z
    }
    fn prime(&mut self) {
        SoftSphere::prime(self)
    }
    fn step(&mut self) -> Removed {
        SoftSphere::step(self)
    }
    fn step_ahead(&mut self) -> Removed {
        SoftSphere::step_ahead(self)
    }
    fn workers(&self) -> Option<std::sync::Arc<crate::soft_sphere::team::Workers>> {
        self.pool.clone()
    }
    fn remove(&mut self, i: usize) {
        SoftSphere::remove(self, i)
    }
    fn revive(&mut self, i: usize, x: Vector3<f64>) {
        SoftSphere::revive(self, i, x)
    }
    fn set_wall(&mut self, w: usize, on: bool) {
        SoftSphere::set_wall(self, w, on)
    }
    fn move_wall(
        &mut self,
        w: usize,
        offset: Vector3<f64>,
        velocity: Vector3<f64>,
        radial_rate: f64,
    ) {
        SoftSphere::move_wall(self, w, offset, velocity, radial_rate)
    }
    fn reshape_wall(&mut self, w: usize, wall: Wall, travel: f64) -> Result<(), DemError> {
        SoftSphere::reshape_wall(self, w, wall, travel);
        Ok(())
    }
    fn alive_count(&self) -> usize {
        SoftSphere::alive_count(self)
    }
    fn kinetic_energy(&self) -> (f64, f64) {
        SoftSphere::kinetic_energy(self)
    }
    fn is_finite(&self) -> bool {
        SoftSphere::is_finite(self)
    }
    fn as_soft_sphere(&self) -> Option<&SoftSphere> {
        Some(self)
    }
    fn as_soft_sphere_mut(&mut self) -> Option<&mut SoftSphere> {
        Some(self)
    }
}
