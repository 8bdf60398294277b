//! The silo-mini start as a generator: a jittered triangular lattice of equal grains in the
//! cylinder, layer by layer from the bottom, the top layer a random subset so that the count is
//! exact. `silo pack` writes it as the particle file (`id,x,y,z,d`) and as a LIGGGHTS
//! `read_data` file; `bench/silo-mini/init_particles.csv` and `data.silo` are this generator's
//! output for seed 12345, and a test checks them byte for byte.
//!
//! The random choices (which sites of the top layer are kept, the jitter) come from a Mersenne
//! Twister (MT19937, the `rand_mt` crate) seeded with [`Lattice::seed`], drawn the way CPython's
//! `random` module draws them (`uniform` from 53-bit doubles, `shuffle` by rejection sampling),
//! so the file can also be remade by any tool that uses that generator.
//!
//! ```
//! use silo_dem::pack::Lattice;
//!
//! let lattice = Lattice { grains: 200, ..Lattice::silo_mini(7) };
//! let packing = lattice.build().unwrap();
//! assert_eq!(packing.centres.len(), 200);
//! // every centre clears the wall by the lattice's gap
//! let reach = lattice.silo_radius - lattice.grain_diameter / 2.0 - lattice.wall_gap;
//! assert!(packing.centres.iter().all(|c| c[0].hypot(c[1]) <= reach));
//! assert_eq!(packing.particle_file().lines().count(), 201);
//! ```

use std::fmt::Write as _;

use rand_mt::Mt;
use thiserror::Error;

/// A lattice that cannot be built.
#[derive(Debug, Error, PartialEq)]
pub enum PackError {
    /// A parameter is out of its range.
    #[error("invalid `{field}` = {value}: {reason}")]
    Invalid {
        /// the parameter
        field: &'static str,
        /// its value
        value: f64,
        /// the range it must be in
        reason: &'static str,
    },
}

/// A jittered triangular (hexagonal) lattice in a cylinder of radius [`Lattice::silo_radius`]
/// around the z axis, above the bottom at z = 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lattice {
    /// cylinder radius R_s \[m\]
    pub silo_radius: f64,
    /// grain diameter d \[m\]
    pub grain_diameter: f64,
    /// lattice spacing a, in a layer and between layers \[m\]; above d + 2 jitter, so that no two
    /// grains overlap
    pub spacing: f64,
    /// half width of the uniform jitter of each coordinate \[m\]
    pub jitter: f64,
    /// clearance between a grain and the wall, and between the first layer and the bottom \[m\]
    pub wall_gap: f64,
    /// number of grains \[-\]
    pub grains: usize,
    /// seed of the MT19937 generator \[-\]
    pub seed: u32,
}

impl Lattice {
    /// The silo-mini start: R_s = 15 mm, d = 2 mm, a = 2.4 mm, jitter +-0.1 mm, clearance
    /// 0.2 mm, 6000 grains (50 layers, the last one partial).
    pub fn silo_mini(seed: u32) -> Self {
        Self {
            silo_radius: 0.015,
            grain_diameter: 0.002,
            spacing: 0.0024,
            jitter: 0.0001,
            wall_gap: 0.0002,
            grains: 6000,
            seed,
        }
    }

    fn validate(&self) -> Result<(), PackError> {
        let positive = |field, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(PackError::Invalid {
                    field,
                    value,
                    reason: "must be a finite number > 0",
                })
            }
        };
        if self.grains == 0 {
            return Err(PackError::Invalid {
                field: "grains",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        positive("silo_radius", self.silo_radius)?;
        positive("grain_diameter", self.grain_diameter)?;
        positive("spacing", self.spacing)?;
        if !(self.jitter.is_finite() && self.jitter >= 0.0) {
            return Err(PackError::Invalid {
                field: "jitter",
                value: self.jitter,
                reason: "must be a finite number >= 0",
            });
        }
        if !(self.wall_gap.is_finite() && self.wall_gap >= 0.0) {
            return Err(PackError::Invalid {
                field: "wall_gap",
                value: self.wall_gap,
                reason: "must be a finite number >= 0",
            });
        }
        if self.spacing < self.grain_diameter + 2.0 * self.jitter {
            return Err(PackError::Invalid {
                field: "spacing",
                value: self.spacing,
                reason: "must be at least grain_diameter + 2 jitter (jittered grains would overlap)",
            });
        }
        if self.site_reach() < self.spacing {
            return Err(PackError::Invalid {
                field: "silo_radius",
                value: self.silo_radius,
                reason: "leaves no room for a lattice site beside the axis",
            });
        }
        Ok(())
    }

    /// Largest distance of a centre from the axis before jitter \[m\].
    fn site_reach(&self) -> f64 {
        let rmax = self.silo_radius - self.grain_diameter / 2.0 - self.wall_gap;
        rmax - self.jitter * std::f64::consts::SQRT_2
    }

    /// The grains' centres \[m\], in the order of the file: layer by layer from the bottom, each
    /// layer row by row. Every grain clears the wall and the bottom by at least
    /// [`Lattice::wall_gap`] and its neighbours by `spacing - d - 2 jitter`.
    pub fn centres(&self) -> Result<Vec<[f64; 3]>, PackError> {
        self.validate()?;
        let mut rng = Python::new(self.seed);
        let a = self.spacing;
        let rmax = self.silo_radius - self.grain_diameter / 2.0 - self.wall_gap;
        let reach = self.site_reach();
        let z0 = self.grain_diameter / 2.0 + self.wall_gap;
        // sites up to 2 nmax lattice steps out cover the disc (rmax / a + 2 per direction)
        let nmax = (rmax / a) as i64 + 2;
        let mut sites: Vec<[f64; 3]> = Vec::with_capacity(self.grains);
        let mut layer_index = 0_u64;
        while sites.len() < self.grains {
            let z = z0 + layer_index as f64 * a;
            let (ox, oy) = if layer_index % 2 == 0 {
                (0.0, 0.0)
            } else {
                (a / 2.0, a * 3f64.sqrt() / 6.0)
            };
            let mut layer = Vec::new();
            for j in -2 * nmax..=2 * nmax {
                for i in -2 * nmax..=2 * nmax {
                    let x = ox + (i as f64 + 0.5 * j as f64) * a;
                    let y = oy + j as f64 * a * 3f64.sqrt() / 2.0;
                    if x.hypot(y) <= reach {
                        layer.push([x, y, z]);
                    }
                }
            }
            if sites.len() + layer.len() > self.grains {
                rng.shuffle(&mut layer);
                layer.truncate(self.grains - sites.len());
            }
            sites.extend(layer);
            layer_index += 1;
        }
        let w = self.jitter;
        Ok(sites
            .into_iter()
            .map(|s| {
                let x = s[0] + rng.uniform(-w, w);
                let y = s[1] + rng.uniform(-w, w);
                let z = s[2] + rng.uniform(-w, w);
                [x, y, z]
            })
            .collect())
    }

    /// The packing: [`Lattice::centres`] with the grains' diameter.
    pub fn build(&self) -> Result<Packing, PackError> {
        Ok(Packing {
            centres: self.centres()?,
            grain_diameter: self.grain_diameter,
        })
    }
}

/// Equal grains at rest, ready to be written.
#[derive(Debug, Clone, PartialEq)]
pub struct Packing {
    /// the grains' centres \[m\]
    pub centres: Vec<[f64; 3]>,
    /// their diameter d \[m\]
    pub grain_diameter: f64,
}

impl Packing {
    /// Height of the highest centre \[m\] (0 for no grain).
    pub fn top(&self) -> f64 {
        self.centres.iter().map(|c| c[2]).fold(0.0, f64::max)
    }

    /// The particle file (`id,x,y,z,d` \[m\], ids from 1, nine decimals of mantissa), as
    /// [`crate::io::particles::read_particle_file`] reads it.
    pub fn particle_file(&self) -> String {
        let mut text = String::from("id,x,y,z,d\n");
        let d = sci(self.grain_diameter, 6);
        for (i, c) in self.centres.iter().enumerate() {
            let (x, y, z) = (sci(c[0], 9), sci(c[1], 9), sci(c[2], 9));
            let _ = writeln!(text, "{},{x},{y},{z},{d}", i + 1);
        }
        text
    }

    /// The same grains as a LIGGGHTS `read_data` file (`atom_style granular`: id, type,
    /// diameter \[m\], density \[kg/m^3\], x, y, z \[m\]) in the box from `lo` to `hi` \[m\].
    pub fn liggghts_data(&self, density: f64, lo: [f64; 3], hi: [f64; 3]) -> String {
        let mut text = String::from("silo-mini initial lattice (written by `silo pack`)\n\n");
        let _ = write!(text, "{} atoms\n1 atom types\n\n", self.centres.len());
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(text, "{} {} {axis}lo {axis}hi", lo[k], hi[k]);
        }
        text.push_str("\nAtoms\n\n");
        let d = sci(self.grain_diameter, 6);
        for (i, c) in self.centres.iter().enumerate() {
            let (x, y, z) = (sci(c[0], 9), sci(c[1], 9), sci(c[2], 9));
            let _ = writeln!(text, "{} 1 {d} {density:.1} {x} {y} {z}", i + 1);
        }
        text
    }
}

/// `x` in scientific notation with `digits` decimals and an exponent of at least two digits
/// with its sign (`-4.867009658e-03`), as C's `printf("%.*e")` writes it.
pub fn sci(x: f64, digits: usize) -> String {
    let text = format!("{x:.digits$e}");
    match text.split_once('e') {
        Some((mantissa, exponent)) => {
            let (sign, magnitude) = match exponent.strip_prefix('-') {
                Some(m) => ('-', m),
                None => ('+', exponent),
            };
            format!("{mantissa}e{sign}{magnitude:0>2}")
        }
        None => text,
    }
}

/// MT19937 drawn as CPython's `random.Random` draws from it.
struct Python(Mt);

impl Python {
    /// `random.Random(seed)` for a seed below 2^32: the key is the seed's one 32-bit word.
    fn new(seed: u32) -> Self {
        Self(Mt::new_with_key([seed]))
    }

    /// `random()`: a double in [0, 1) from 27 + 26 bits.
    fn random(&mut self) -> f64 {
        let a = f64::from(self.0.next_u32() >> 5);
        let b = f64::from(self.0.next_u32() >> 6);
        (a * 67_108_864.0 + b) * (1.0 / 9_007_199_254_740_992.0)
    }

    /// `uniform(a, b)`.
    fn uniform(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.random()
    }

    /// `_randbelow(n)` for 0 < n < 2^32: `bit_length(n)` bits, drawn again while >= n.
    fn below(&mut self, n: u32) -> u32 {
        let bits = 32 - n.leading_zeros();
        loop {
            let r = self.0.next_u32() >> (32 - bits);
            if r < n {
                return r;
            }
        }
    }

    /// `shuffle(items)`: Fisher-Yates from the end.
    fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u32 + 1) as usize;
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generator_draws_cpythons_first_doubles() {
        // python3 -c "import random; r = random.Random(12345); print([r.random() for _ in range(3)])"
        let mut r = Python::new(12345);
        let got = [r.random(), r.random(), r.random()];
        assert_eq!(
            got,
            [
                0.41661987254534116,
                0.010169169457068361,
                0.8252065092537432
            ]
        );
    }

    #[test]
    fn scientific_notation_has_a_two_digit_signed_exponent() {
        assert_eq!(sci(-4.867009658e-3, 9), "-4.867009658e-03");
        assert_eq!(sci(0.002, 6), "2.000000e-03");
        assert_eq!(sci(12.5, 2), "1.25e+01");
        assert_eq!(sci(0.0, 3), "0.000e+00");
        assert_eq!(sci(3.0e-120, 1), "3.0e-120");
    }

    #[test]
    fn a_shuffle_is_a_permutation() {
        let mut r = Python::new(3);
        let mut v: Vec<u32> = (0..100).collect();
        r.shuffle(&mut v);
        let mut sorted = v.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..100).collect::<Vec<_>>());
        assert_ne!(v, sorted, "100 items stay in order with probability 1/100!");
    }

    #[test]
    fn bad_parameters_are_refused_by_name() {
        let bad = Lattice {
            spacing: 0.0021,
            ..Lattice::silo_mini(1)
        };
        let e = bad.centres().unwrap_err();
        assert!(e.to_string().contains("`spacing` = 0.0021"), "{e}");
        let bad = Lattice {
            grain_diameter: f64::NAN,
            ..Lattice::silo_mini(1)
        };
        assert!(matches!(
            bad.centres(),
            Err(PackError::Invalid {
                field: "grain_diameter",
                ..
            })
        ));
        let bad = Lattice {
            silo_radius: 0.002,
            ..Lattice::silo_mini(1)
        };
        assert!(bad.centres().is_err());
    }

    #[test]
    fn no_two_grains_overlap_and_all_lie_inside() {
        let l = Lattice {
            grains: 1500,
            ..Lattice::silo_mini(99)
        };
        let c = l.centres().unwrap();
        assert_eq!(c.len(), 1500);
        let clear = l.spacing - 2.0 * l.jitter * 3f64.sqrt();
        for (i, p) in c.iter().enumerate() {
            assert!(p[0].hypot(p[1]) + l.grain_diameter / 2.0 <= l.silo_radius - l.wall_gap);
            assert!(p[2] - l.grain_diameter / 2.0 >= l.wall_gap - l.jitter - 1e-15);
            for q in &c[i + 1..] {
                let d =
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                assert!(d >= clear.min(l.grain_diameter), "{d}");
            }
        }
    }
}
