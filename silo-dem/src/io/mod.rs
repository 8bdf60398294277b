//! Files: checkpoints ([`checkpoint`]), VTK snapshots and wall loads for ParaView ([`vtk`]),
//! particle files ([`particles`]) and the silo-mini lattice that writes one ([`pack`]).

pub mod checkpoint;
pub mod pack;
pub mod particles;
pub mod vtk;
