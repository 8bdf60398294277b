//! Files: checkpoints ([`checkpoint`]), VTK snapshots and wall loads for ParaView ([`vtk`]),
//! particle files ([`particles`]), the silo-mini lattice that writes one ([`pack`]) and STL
//! meshes ([`stl`]). This room depends on the state types ([`crate::backend`]), the physics and
//! the errors only: the driver's state and rapier's world enter a checkpoint as type
//! parameters.

pub mod checkpoint;
pub mod pack;
pub mod particles;
pub mod stl;
pub mod vtk;
