//! The walls of a run in the order every engine and the driver share: a wall's [`WallId`] is
//! its place in [`Setup::walls`](crate::backend::Setup::walls) and in the state's per-wall
//! arrays (`wall_on`, `wall_motion`, the wall histories, the accounts' `wall_work`).

/// A wall's index in [`Setup::walls`](crate::backend::Setup::walls) and the per-wall arrays.
pub type WallId = usize;

/// Index of the cylinder in the wall list.
pub const WALL_CYLINDER: WallId = 0;
/// Index of the bottom plate (with the orifice).
pub const WALL_BOTTOM: WallId = 1;
/// Index of the shutter that closes the orifice while filling.
pub const WALL_SHUTTER: WallId = 2;
/// Index of the piston on the free surface (present only with a piston drive).
pub const WALL_PISTON: WallId = 3;
/// Number of walls of a run.
pub const WALLS: usize = 4;
