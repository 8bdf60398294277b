//! What the grains and the walls are, whatever engine moves them: the contact laws
//! ([`contact`]), the analytic wall shapes ([`walls`]), walls of triangles ([`mesh`]) and the
//! Rayleigh time that bounds the time step ([`timescale`]). Nothing here knows an engine, a run
//! or a file format beyond the mesh's STL.

pub mod contact;
pub mod mesh;
pub mod timescale;
pub mod walls;
