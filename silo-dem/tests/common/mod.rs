//! Small DEM systems shared by the integration tests.

use silo_model::Scenario;

/// A small silo: R_s = 6 mm, D_o = 10 mm (5 grains), `n` grains of 2 mm inserted on the seeded
/// lattice; the silo-mini material; short phases.
pub fn small(n: usize, settle: f64, discharge: f64) -> Scenario {
    let mut s = Scenario::silo_mini();
    s.name = "small".into();
    s.silo.radius = 0.006;
    s.silo.orifice_diameter = 0.010;
    s.dem.grains = Some(n);
    s.dem.settle_time = settle;
    s.dem.settle_max_time = settle.max(s.dem.settle_max_time);
    s.dem.discharge_time = discharge;
    s.dem.sample_interval = 0.005;
    s
}
