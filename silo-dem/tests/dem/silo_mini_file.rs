//! The silo-mini reference start (`bench/silo-mini/init_particles.csv`) reads as its SPEC.md
//! describes it: 6000 monodisperse 2 mm grains inside the R_s = 15 mm cylinder, above the
//! bottom, without overlaps; and it is, byte for byte, what `silo pack` makes (as is the
//! LIGGGHTS copy `data.silo`).

use std::path::{Path, PathBuf};

use silo_dem::pack::Lattice;
use silo_dem::particles::read_particle_file;

/// A file of the repository's silo-mini case; a missing one fails the test.
fn bench(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../bench/silo-mini")
        .join(name);
    assert!(path.is_file(), "{} is missing", path.display());
    path
}

/// Fails with the first line where the shipped file and the generated text differ.
fn same_text(name: &str, shipped: &str, made: &str) {
    for (k, (a, b)) in shipped.lines().zip(made.lines()).enumerate() {
        assert_eq!(a, b, "{name}, line {}: shipped vs generated", k + 1);
    }
    assert_eq!(shipped.len(), made.len(), "{name}: lengths differ");
    assert!(shipped == made, "{name}: line ends differ");
}

#[test]
fn the_shipped_start_is_what_the_generator_makes() {
    let packing = Lattice::silo_mini(12345).build().unwrap();
    let shipped = std::fs::read_to_string(bench("init_particles.csv")).unwrap();
    assert_eq!(shipped.lines().count(), 6001);
    same_text("init_particles.csv", &shipped, &packing.particle_file());
    let data = std::fs::read_to_string(bench("data.silo")).unwrap();
    let made = packing.liggghts_data(2000.0, [-0.016, -0.016, -0.01], [0.016, 0.016, 0.17]);
    same_text("data.silo", &data, &made);
    // another seed is another packing
    let other = Lattice::silo_mini(12346).build().unwrap();
    assert_ne!(other.particle_file(), shipped);
}

#[test]
fn silo_mini_start_matches_its_spec() {
    let grains = read_particle_file(bench("init_particles.csv")).unwrap();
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
