//! The half Verlet list with its pair history, as the state holds it (a checkpoint writes it):
//! the pairs in compressed rows, the tangential displacement of each, and the rows across
//! chunks. The soft-sphere engine builds it ([`crate::soft_sphere::neighbours`]); rapier leaves
//! it empty.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The half Verlet list with its pair history.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct NeighbourList {
    /// row starts: the partners of grain i are `partner[start[i]..start[i + 1]]`
    pub start: Vec<u32>,
    /// partner j > i of each pair, ascending within a row
    pub partner: Vec<u32>,
    /// tangential displacement of i relative to j stored for each pair \[m\]
    pub shear: Vec<Vector3<f64>>,
    /// transposed rows of the pairs whose two grains lie in different chunks
    /// ([`chunk_len`](crate::soft_sphere::neighbours::chunk_len)):
    /// the pairs in which grain j is such a partner are `in_pair[in_start[j]..in_start[j + 1]]`,
    /// ascending
    pub in_start: Vec<u32>,
    /// pair indices of the transposed rows
    pub in_pair: Vec<u32>,
    /// grain positions when the list was built \[m\]
    pub ref_pos: Vec<Vector3<f64>>,
    /// the skin the list was built with \[m\]
    pub skin: f64,
    /// the longest row \[-\]
    pub max_row: usize,
}

impl NeighbourList {
    /// Number of pairs in the list.
    pub fn len(&self) -> usize {
        self.partner.len()
    }

    /// Whether the list holds no pair.
    pub fn is_empty(&self) -> bool {
        self.partner.is_empty()
    }

    /// Checks a list read from a file against `n` grains: rows ascending from 0 to the number
    /// of pairs, every partner j of row i with i < j < n, one history per pair. Returns what is
    /// wrong.
    pub fn check(&self, n: usize) -> Result<(), String> {
        if self.start.len() != n + 1 || self.start.first() != Some(&0) {
            return Err(format!("{} row starts for {n} grains", self.start.len()));
        }
        if *self.start.last().expect("n + 1 starts") as usize != self.partner.len()
            || self.shear.len() != self.partner.len()
        {
            return Err(format!(
                "the rows end at {}, with {} partners and {} histories",
                self.start[n],
                self.partner.len(),
                self.shear.len()
            ));
        }
        for i in 0..n {
            let (a, b) = (self.start[i] as usize, self.start[i + 1] as usize);
            if a > b {
                return Err(format!("row {i} starts after it ends ({a} > {b})"));
            }
            if let Some(&j) = self.partner[a..b]
                .iter()
                .find(|&&j| j as usize <= i || j as usize >= n)
            {
                return Err(format!("row {i} holds partner {j} (of {n} grains)"));
            }
        }
        Ok(())
    }
}
