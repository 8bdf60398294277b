//! The silo-mini reference start (`../shared/bench/silo-mini/init_particles.csv`) reads as
//! SPEC.md describes it: 6000 monodisperse 2 mm grains inside the R_s = 15 mm cylinder, above the
//! bottom, without overlaps.

use std::path::Path;

use silo_dem::particles::read_particle_file;

#[test]
fn silo_mini_start_matches_its_spec() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/bench/silo-mini/init_particles.csv");
    let grains = read_particle_file(&path).unwrap();
    assert_eq!(grains.len(), 6000);
    for g in &grains {
        assert!((g.diameter - 0.002).abs() < 1e-12);
        let rho = (g.position.x.powi(2) + g.position.y.powi(2)).sqrt();
        assert!(
            rho + 0.001 <= 0.015 + 1e-9,
            "grain {} touches the wall",
            g.id
        );
        assert!(
            g.position.z >= 0.001 - 1e-9,
            "grain {} below the bottom",
            g.id
        );
    }
    // no overlaps: check neighbours in z-sorted order within one diameter
    let mut sorted = grains.clone();
    sorted.sort_by(|a, b| a.position.z.total_cmp(&b.position.z));
    for i in 0..sorted.len() {
        for j in i + 1..sorted.len() {
            if sorted[j].position.z - sorted[i].position.z >= 0.002 {
                break;
            }
            let d = (sorted[j].position - sorted[i].position).norm();
            assert!(
                d >= 0.002 - 1e-9,
                "grains {} and {} overlap",
                sorted[i].id,
                sorted[j].id
            );
        }
    }
}
