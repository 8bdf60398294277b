//! The hot loops give the same bits with AVX2 and without (a process of its own: the choice is
//! global).

// the engine tests' small systems (this test needs a process of its own, so it cannot be one
// of their modules)
#[path = "dem/common.rs"]
#[allow(dead_code)]
mod common;

use silo_dem::Simulation;
use silo_model::Scenario;

/// A discharge of 1300 grains of spread sizes (pairs across chunks, walls, the orifice's rim): positions,
/// velocities and the energy accounts, as bits.
fn run(s: &Scenario, threads: usize) -> (Vec<u64>, [u64; 4]) {
    let mut sim = Simulation::new(s.clone(), threads).unwrap();
    sim.run(&mut (), None).unwrap();
    let st = sim.engine.state();
    let mut bits = Vec::new();
    for i in 0..st.pos.len() {
        for v in [st.pos[i], st.vel[i], st.omega[i]] {
            bits.extend(v.iter().map(|x| x.to_bits()));
        }
    }
    let a = &st.accounts;
    let c = &st.contact;
    (
        bits,
        [
            a.gravity_work.to_bits(),
            a.normal_damping.to_bits(),
            c.elastic_normal.to_bits(),
            c.virial_silo.to_bits(),
        ],
    )
}

#[test]
fn avx2_and_the_baseline_give_the_same_bits() {
    // as the engine's thread-count test: more grains than one chunk; sizes spread, so that
    // the two grains of a contact differ in every input
    let mut s = common::small(1300, 0.02, 0.02);
    s.dem.size_spread = 0.1;
    let vector = silo_dem::isa::instruction_set();
    // one thread (the fused serial pass) and two (the parallel passes)
    let fast = [run(&s, 1), run(&s, 2)];
    silo_dem::isa::allow_avx2(false);
    assert_eq!(silo_dem::isa::instruction_set(), "baseline");
    let base = [run(&s, 1), run(&s, 2)];
    silo_dem::isa::allow_avx2(true);
    assert_eq!(silo_dem::isa::instruction_set(), vector);
    for (f, b) in fast.iter().zip(&base) {
        assert!(f.0.len() > 1000 * 9, "{} state values", f.0.len());
        // the discharge did something: gravity worked and the springs hold energy
        assert!(f64::from_bits(f.1[0]) > 0.0 && f64::from_bits(f.1[2]) > 0.0);
        assert_eq!(f.1, b.1, "energy accounts with {vector} and the baseline");
        assert!(
            f.0 == b.0,
            "grain states with {vector} and the baseline differ"
        );
    }
}
