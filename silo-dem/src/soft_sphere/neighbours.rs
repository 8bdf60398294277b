//! Neighbour search: a cell list builds a half Verlet list (pairs i < j closer than
//! r_i + r_j + skin) in compressed rows, with the contact history (the tangential displacement)
//! stored beside each pair. The list is rebuilt when a grain has moved more than half the skin;
//! the history of the pairs that persist is carried over by key.
//!
//! Everything here is deterministic: rows are built independently and concatenated in order, so
//! the list does not depend on the number of threads.

use nalgebra::Vector3;

pub use crate::backend::NeighbourList;
use crate::soft_sphere::team::Workers;

/// About how many rows make a work unit of every parallel loop (a chunk): large enough that most
/// partners of a grain lie in its own chunk (the engine numbers the grains in layers:
/// [`spatial_order`](crate::soft_sphere::spatial_order)). See [`chunk_len`].
pub const CHUNK: usize = 512;

/// Rows per chunk in a system of `n` grains: `n` cut into 4k chunks of about [`CHUNK`] rows,
/// k = ceil(n / (4 CHUNK)), all as long but the last (below 10 grains and above 260 000 some
/// sizes give a chunk or a few fewer than 4k). A function of `n` alone, so that sums reduced chunk by chunk do
/// not depend on the number of threads; chunks of one length, so that 2 or 4 threads share
/// them evenly (with 11.7 chunks of 512 for 6000 grains, one thread of two had half a chunk
/// less work than the other in every pass, and waited for it).
pub fn chunk_len(n: usize) -> usize {
    let chunks = 4 * n.div_ceil(4 * CHUNK).max(1);
    n.div_ceil(chunks).max(1)
}

/// One chunk's rows as the search finds them: the row lengths, the partners, and the pairs
/// with partners in later chunks as (partner, pair from the chunk's first).
type ChunkRows = (Vec<u32>, Vec<u32>, Vec<(u32, u32)>);

impl NeighbourList {
    /// Builds the list for `pos`/`radius`, skipping grains with `active[i] == false`, and carries
    /// over the history of `previous` (whose grain indices map to the new ones by `map`:
    /// `map[old] = Some(new)`, or `None` for a grain that is gone). With `workers` the rows are
    /// found in parallel, chunk by chunk; the list is the same.
    pub fn build(
        pos: &[Vector3<f64>],
        radius: &[f64],
        active: &[bool],
        skin: f64,
        previous: Option<(&NeighbourList, &[Option<u32>])>,
        workers: Option<&Workers>,
    ) -> NeighbourList {
        let n = pos.len();
        let ch = chunk_len(n);
        let grid = Grid::new(pos, radius, active, skin);
        // a chunk's rows, and its pairs with partners in later chunks as (partner, pair from
        // the chunk's first)
        let rows = |range: std::ops::Range<usize>| {
            let mut counts = Vec::with_capacity(range.len());
            let mut partners: Vec<u32> = Vec::with_capacity(range.len() * 8);
            let mut crossing = Vec::new();
            let mut row = Vec::with_capacity(32);
            let end = range.end;
            for i in range {
                row.clear();
                if active[i] {
                    grid.candidates(i, pos, radius, skin, &mut row);
                    row.sort_unstable();
                }
                counts.push(row.len() as u32);
                let k0 = partners.len();
                partners.extend_from_slice(&row);
                let first = row.partition_point(|&j| (j as usize) < end);
                crossing.extend((first..row.len()).map(|q| (row[q], (k0 + q) as u32)));
            }
            (counts, partners, crossing)
        };
        let chunk =
            |c: usize| crate::soft_sphere::isa::fast(|| rows(c * ch..((c + 1) * ch).min(n)));
        let chunks: Vec<ChunkRows> = match workers {
            Some(w) => w.map((0..n.div_ceil(ch)).collect(), chunk),
            None => (0..n.div_ceil(ch)).map(chunk).collect(),
        };
        let total: usize = chunks.iter().map(|c| c.1.len()).sum();
        let mut start = Vec::with_capacity(n + 1);
        let mut partner = Vec::with_capacity(total);
        let mut crossing = Vec::new();
        start.push(0u32);
        for (counts, partners, cross) in &chunks {
            let k0 = partner.len() as u32;
            let mut s = *start.last().unwrap();
            for &c in counts {
                s += c;
                start.push(s);
            }
            partner.extend_from_slice(partners);
            crossing.extend(cross.iter().map(|&(j, k)| (j, k0 + k)));
        }
        let (in_start, in_pair) = transpose_pairs(n, &crossing);
        let max_row = start
            .windows(2)
            .map(|w| (w[1] - w[0]) as usize)
            .max()
            .unwrap_or(0);
        let mut list = NeighbourList {
            max_row,
            start,
            partner,
            shear: vec![Vector3::zeros(); total],
            in_start,
            in_pair,
            ref_pos: pos.to_vec(),
            skin,
        };
        if let Some((old, map)) = previous {
            list.carry_history(old, map, workers);
        }
        list
    }

    /// Copies the history of the pairs of `old` that are still in `self`.
    fn carry_history(
        &mut self,
        old: &NeighbourList,
        map: &[Option<u32>],
        workers: Option<&Workers>,
    ) {
        // a numbering that keeps the order of the grains left (no renumbering in space: only
        // the grains that are gone dropped) keeps every old row's partners ascending: each new
        // row takes its history from one old row, row by row and chunk by chunk
        let mut from = vec![u32::MAX; self.start.len().saturating_sub(1)];
        let mut last = None;
        let mut keeps_order = true;
        for (i, &a) in map.iter().enumerate() {
            if let Some(a) = a {
                keeps_order &= last.is_none_or(|l| a > l) && (a as usize) < from.len();
                if !keeps_order {
                    break;
                }
                from[a as usize] = i as u32;
                last = Some(a);
            }
        }
        if keeps_order {
            self.carry_rows(old, map, &from, workers);
        } else {
            self.carry_by_key(old, map);
        }
    }

    /// [`Self::carry_history`] for a numbering that keeps the order: new row a's history is
    /// that of old row `from[a]` (`u32::MAX`: a grain new to the list), whose partners, mapped,
    /// are ascending as the new row's are.
    fn carry_rows(
        &mut self,
        old: &NeighbourList,
        map: &[Option<u32>],
        from: &[u32],
        workers: Option<&Workers>,
    ) {
        let n = from.len();
        let ch = chunk_len(n);
        let (start, partner) = (&self.start, &self.partner);
        let rows = |(c, shear): (usize, &mut [Vector3<f64>])| {
            let first = c * ch;
            let k0 = start[first] as usize;
            for a in first..((c + 1) * ch).min(n) {
                let i = from[a] as usize;
                if i == u32::MAX as usize {
                    continue;
                }
                let new = start[a] as usize..start[a + 1] as usize;
                let (mut k, mut q) = (new.start, old.start[i] as usize);
                let q_end = old.start[i + 1] as usize;
                while k < new.end && q < q_end {
                    let Some(b) = map[old.partner[q] as usize] else {
                        q += 1;
                        continue;
                    };
                    match b.cmp(&partner[k]) {
                        std::cmp::Ordering::Less => q += 1,
                        std::cmp::Ordering::Greater => k += 1,
                        std::cmp::Ordering::Equal => {
                            shear[k - k0] = old.shear[q];
                            (k, q) = (k + 1, q + 1);
                        }
                    }
                }
            }
        };
        // the histories split at the chunks' first pairs
        let mut parts = Vec::with_capacity(n.div_ceil(ch));
        let mut rest: &mut [Vector3<f64>] = &mut self.shear;
        let mut taken = 0usize;
        for c in 0..n.div_ceil(ch) {
            let end = start[((c + 1) * ch).min(n)] as usize;
            let (part, r) = std::mem::take(&mut rest).split_at_mut(end - taken);
            parts.push((c, part));
            rest = r;
            taken = end;
        }
        match workers {
            Some(w) => {
                w.map(parts, rows);
            }
            None => parts.into_iter().for_each(rows),
        }
    }

    /// [`Self::carry_history`] for any numbering: the old pairs' histories sorted by the new
    /// pair's key, merged with the new rows.
    fn carry_by_key(&mut self, old: &NeighbourList, map: &[Option<u32>]) {
        // (key, shear of the lower index relative to the higher one), from the old list
        let mut kept: Vec<(u64, Vector3<f64>)> = Vec::new();
        let mut sorted = true;
        let mut last = 0u64;
        for i in 0..old.start.len().saturating_sub(1) {
            let Some(a) = map[i] else { continue };
            for k in old.start[i] as usize..old.start[i + 1] as usize {
                let s = old.shear[k];
                if s == Vector3::zeros() {
                    continue;
                }
                let Some(b) = map[old.partner[k] as usize] else {
                    continue;
                };
                let (key, s) = if a < b {
                    (((a as u64) << 32) | b as u64, s)
                } else {
                    (((b as u64) << 32) | a as u64, -s)
                };
                sorted &= key > last || kept.is_empty();
                last = key;
                kept.push((key, s));
            }
        }
        if !sorted {
            kept.sort_unstable_by_key(|e| e.0);
        }
        let mut it = kept.into_iter().peekable();
        for i in 0..self.start.len() - 1 {
            for k in self.start[i] as usize..self.start[i + 1] as usize {
                let key = ((i as u64) << 32) | self.partner[k] as u64;
                while it.peek().is_some_and(|e| e.0 < key) {
                    it.next();
                }
                if let Some(e) = it.peek()
                    && e.0 == key
                {
                    self.shear[k] = e.1;
                    it.next();
                }
            }
        }
    }

    /// Finds the transposed rows of the pairs across chunks (`in_start`, `in_pair`) from the
    /// rows, for the chunks ([`chunk_len`]) of this build.
    pub fn transpose_rows(&mut self) {
        let n = self.start.len().saturating_sub(1);
        (self.in_start, self.in_pair) = transpose(n, &self.start, &self.partner);
    }

    /// Whether a grain has moved more than half the skin since the list was built, given the
    /// largest squared displacement `max_disp2` \[m^2\].
    pub fn needs_rebuild(&self, max_disp2: f64) -> bool {
        4.0 * max_disp2 > self.skin * self.skin
    }
}

/// Transposes the rows of the pairs that cross a chunk boundary: for each grain, the ascending
/// list of those pairs where it is the partner.
fn transpose(n: usize, start: &[u32], partner: &[u32]) -> (Vec<u32>, Vec<u32>) {
    let ch = chunk_len(n);
    // a row's partners are ascending, and all later than its grain: those in later chunks
    // are the end of the row
    let mut crossing = Vec::new();
    for i in 0..n {
        let end = (i / ch + 1) * ch;
        let (a, b) = (start[i] as usize, start[i + 1] as usize);
        let first = a + partner[a..b].partition_point(|&j| (j as usize) < end);
        crossing.extend((first..b).map(|k| (partner[k], k as u32)));
    }
    transpose_pairs(n, &crossing)
}

/// [`transpose`] from the pairs that cross a chunk boundary, as (partner, pair), ascending by
/// pair.
fn transpose_pairs(n: usize, crossing: &[(u32, u32)]) -> (Vec<u32>, Vec<u32>) {
    let mut in_start = vec![0u32; n + 1];
    for &(j, _) in crossing {
        in_start[j as usize + 1] += 1;
    }
    for j in 0..n {
        in_start[j + 1] += in_start[j];
    }
    let mut fill = in_start.clone();
    let mut in_pair = vec![0u32; crossing.len()];
    for &(j, k) in crossing {
        in_pair[fill[j as usize] as usize] = k;
        fill[j as usize] += 1;
    }
    (in_start, in_pair)
}

/// A uniform grid of cells no smaller than the largest interaction range.
struct Grid {
    origin: Vector3<f64>,
    inv_cell: f64,
    dims: [usize; 3],
    /// grains of cell c: `order[cell_start[c]..cell_start[c + 1]]`
    cell_start: Vec<u32>,
    order: Vec<u32>,
    /// (x, y, z, r) of the grains in `order`, so that a search reads its cells' grains in one
    /// sweep of memory
    packed: Vec<[f64; 4]>,
    cell_of: Vec<u32>,
}

impl Grid {
    fn new(pos: &[Vector3<f64>], radius: &[f64], active: &[bool], skin: f64) -> Grid {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        let mut r_max: f64 = 0.0;
        let mut count = 0usize;
        for i in 0..pos.len() {
            if active[i] {
                lo = lo.inf(&pos[i]);
                hi = hi.sup(&pos[i]);
                r_max = r_max.max(radius[i]);
                count += 1;
            }
        }
        if count == 0 {
            lo = Vector3::zeros();
            hi = Vector3::zeros();
        }
        let mut cell = 2.0 * r_max + skin;
        // keep the grid at most a few cells per grain (a stray grain far away must not make it
        // huge): grow the cells until it fits
        let limit = (4 * count).max(64) as f64;
        let extent = hi - lo;
        loop {
            let cells = (extent / cell).map(|e| e.floor() + 1.0);
            if cells.x * cells.y * cells.z <= limit {
                break;
            }
            cell *= 1.25;
        }
        let dims = [0, 1, 2].map(|a| (extent[a] / cell).floor() as usize + 1);
        let inv_cell = 1.0 / cell;
        let n_cells = dims[0] * dims[1] * dims[2];
        let mut cell_of = vec![u32::MAX; pos.len()];
        let mut cell_start = vec![0u32; n_cells + 1];
        for i in 0..pos.len() {
            if active[i] {
                let c = Self::index(&dims, &Self::coords(&lo, inv_cell, &dims, &pos[i]));
                cell_of[i] = c as u32;
                cell_start[c + 1] += 1;
            }
        }
        for c in 0..n_cells {
            cell_start[c + 1] += cell_start[c];
        }
        let mut fill = cell_start.clone();
        let mut order = vec![0u32; count];
        for i in 0..pos.len() {
            if active[i] {
                let c = cell_of[i] as usize;
                order[fill[c] as usize] = i as u32;
                fill[c] += 1;
            }
        }
        let packed = order
            .iter()
            .map(|&i| {
                let (p, r) = (pos[i as usize], radius[i as usize]);
                [p.x, p.y, p.z, r]
            })
            .collect();
        Grid {
            origin: lo,
            inv_cell,
            dims,
            cell_start,
            order,
            packed,
            cell_of,
        }
    }

    fn coords(
        origin: &Vector3<f64>,
        inv_cell: f64,
        dims: &[usize; 3],
        x: &Vector3<f64>,
    ) -> [usize; 3] {
        [0, 1, 2].map(|a| (((x[a] - origin[a]) * inv_cell) as usize).min(dims[a] - 1))
    }

    fn index(dims: &[usize; 3], c: &[usize; 3]) -> usize {
        (c[2] * dims[1] + c[1]) * dims[0] + c[0]
    }

    /// Appends the active grains j > i within r_i + r_j + skin of grain i (the grid holds the
    /// active grains only).
    #[inline(always)]
    fn candidates(
        &self,
        i: usize,
        pos: &[Vector3<f64>],
        radius: &[f64],
        skin: f64,
        out: &mut Vec<u32>,
    ) {
        debug_assert!(self.cell_of[i] != u32::MAX);
        let c = Self::coords(&self.origin, self.inv_cell, &self.dims, &pos[i]);
        let range = |a: usize| c[a].saturating_sub(1)..=(c[a] + 1).min(self.dims[a] - 1);
        let (xi, ri) = (pos[i], radius[i]);
        let xs = range(0);
        for cz in range(2) {
            for cy in range(1) {
                // the cells of a row along x are consecutive in `order`: one slice for the three
                let first = Self::index(&self.dims, &[*xs.start(), cy, cz]);
                let last = Self::index(&self.dims, &[*xs.end(), cy, cz]);
                let cells = self.cell_start[first] as usize..self.cell_start[last + 1] as usize;
                let (order, packed) = (&self.order[cells.clone()], &self.packed[cells]);
                // every member written, kept only if it is a partner: no branch (which grains
                // are partners is as good as random)
                let mut m = out.len();
                out.resize(m + order.len(), 0);
                for (&j, q) in order.iter().zip(packed) {
                    let reach = ri + q[3] + skin;
                    let near = (Vector3::new(q[0], q[1], q[2]) - xi).norm_squared() < reach * reach;
                    out[m] = j;
                    m += (near & (j as usize > i)) as usize;
                }
                out.truncate(m);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cloud(n: usize, seed: u64) -> (Vec<Vector3<f64>>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pos = (0..n)
            .map(|_| Vector3::new(rng.random(), rng.random(), rng.random()) * 0.02)
            .collect();
        let radius = (0..n)
            .map(|_| 0.0008 + 0.0004 * rng.random::<f64>())
            .collect();
        (pos, radius)
    }

    #[test]
    fn chunks_are_of_one_length_and_as_many_as_four_threads_share_evenly() {
        for n in [
            1usize, 10, 100, 1300, 2048, 2049, 4319, 5001, 6000, 20000, 100_000,
        ] {
            let len = chunk_len(n);
            let chunks = n.div_ceil(len);
            // the chunks cover the grains, all as long as the first but the last
            assert!(
                len >= 1 && chunks * len >= n && (chunks - 1) * len < n,
                "{n}"
            );
            // 4k of them, k = ceil(n / (4 CHUNK)), each of about CHUNK grains at most
            let k = n.div_ceil(4 * CHUNK);
            if n >= 10 {
                assert_eq!(chunks, 4 * k, "{n}");
            }
            assert!(len <= CHUNK, "{n}: {len}");
        }
        // 6000 grains: 12 chunks of 500, not 11 of 512 and one of 368
        assert_eq!(chunk_len(6000), 500);
    }

    #[test]
    fn a_damaged_list_is_refused_and_the_crossing_rows_are_found_again() {
        let (pos, radius) = cloud(1200, 3);
        let active = vec![true; pos.len()];
        let list = NeighbourList::build(&pos, &radius, &active, 3e-4, None, None);
        assert!(list.len() > 100 && list.in_pair.len() > 10);
        assert_eq!(list.check(pos.len()), Ok(()));
        assert!(list.check(pos.len() + 1).is_err());
        let (mut low, mut high) = (list.clone(), list.clone());
        let i = (0..pos.len())
            .find(|&i| list.start[i + 1] > list.start[i])
            .unwrap();
        low.partner[list.start[i] as usize] = i as u32;
        let e = low.check(pos.len()).unwrap_err();
        assert!(e.contains(&format!("row {i} holds partner {i}")), "{e}");
        high.partner[list.start[i] as usize] = pos.len() as u32;
        assert!(high.check(pos.len()).is_err());
        // the rows across chunks, wiped (as a list of another build's chunk size would hold
        // them wrong), come back the same
        let mut again = list.clone();
        again.in_start.clear();
        again.in_pair.clear();
        again.transpose_rows();
        assert_eq!(
            (again.in_start, again.in_pair),
            (list.in_start, list.in_pair)
        );
    }

    #[test]
    fn list_holds_exactly_the_pairs_within_reach() {
        let (pos, radius) = cloud(700, 1);
        let active = vec![true; pos.len()];
        let skin = 3e-4;
        let list = NeighbourList::build(&pos, &radius, &active, skin, None, None);
        let mut brute = 0;
        for i in 0..pos.len() {
            for j in i + 1..pos.len() {
                let reach = radius[i] + radius[j] + skin;
                let near = (pos[i] - pos[j]).norm_squared() < reach * reach;
                brute += near as usize;
                let row = &list.partner[list.start[i] as usize..list.start[i + 1] as usize];
                assert_eq!(near, row.binary_search(&(j as u32)).is_ok(), "{i} {j}");
            }
        }
        assert_eq!(brute, list.len());
        // the transpose lists each pair across chunks once, under its partner
        let ch = chunk_len(pos.len());
        let mut crossing = 0;
        for j in 0..pos.len() {
            for &k in &list.in_pair[list.in_start[j] as usize..list.in_start[j + 1] as usize] {
                assert_eq!(list.partner[k as usize] as usize, j);
                crossing += 1;
            }
        }
        let expected = (0..pos.len())
            .map(|i| {
                list.partner[list.start[i] as usize..list.start[i + 1] as usize]
                    .iter()
                    .filter(|&&j| j as usize / ch != i / ch)
                    .count()
            })
            .sum::<usize>();
        assert_eq!(crossing, expected);
        let workers = Workers::new(2).unwrap();
        let parallel = NeighbourList::build(&pos, &radius, &active, skin, None, Some(&workers));
        assert_eq!(parallel.partner, list.partner);
    }

    #[test]
    fn history_follows_the_pairs_through_a_renumbering() {
        let (pos, radius) = cloud(300, 2);
        let active = vec![true; pos.len()];
        let mut list = NeighbourList::build(&pos, &radius, &active, 5e-4, None, None);
        for k in 0..list.len() {
            list.shear[k] = Vector3::new(k as f64, 1.0, 0.0);
        }
        // reverse the numbering and drop grain 0
        let n = pos.len();
        let map: Vec<Option<u32>> = (0..n)
            .map(|i| (i != 0).then(|| (n - 1 - i) as u32))
            .collect();
        let mut new_pos = vec![Vector3::zeros(); n - 1];
        let mut new_r = vec![0.0; n - 1];
        for i in 1..n {
            new_pos[n - 1 - i] = pos[i];
            new_r[n - 1 - i] = radius[i];
        }
        let new = NeighbourList::build(
            &new_pos,
            &new_r,
            &vec![true; n - 1],
            5e-4,
            Some((&list, &map)),
            None,
        );
        for i in 1..n {
            for k in list.start[i] as usize..list.start[i + 1] as usize {
                let j = list.partner[k] as usize;
                let (a, b) = (n - 1 - i, n - 1 - j); // a > b: the pair is stored as (b, a)
                let row = &new.partner[new.start[b] as usize..new.start[b + 1] as usize];
                let kk = new.start[b] as usize + row.binary_search(&(a as u32)).unwrap();
                assert_eq!(new.shear[kk], -list.shear[k]);
            }
        }
    }

    #[test]
    fn history_follows_the_pairs_when_grains_leave_and_the_rest_keep_their_order() {
        // 1500 grains: three chunks, so the rows are carried chunk by chunk
        let (pos, radius) = cloud(1500, 4);
        let active = vec![true; pos.len()];
        let skin = 3e-4;
        let mut list = NeighbourList::build(&pos, &radius, &active, skin, None, None);
        for k in 0..list.len() {
            // some pairs hold no history
            if k % 3 != 0 {
                list.shear[k] = Vector3::new(k as f64, -(k as f64), 0.5);
            }
        }
        // every 7th grain leaves; the others keep their order
        let n = pos.len();
        let mut map = vec![None; n];
        let (mut new_pos, mut new_r) = (Vec::new(), Vec::new());
        for i in (0..n).filter(|i| i % 7 != 3) {
            map[i] = Some(new_pos.len() as u32);
            new_pos.push(pos[i]);
            new_r.push(radius[i]);
        }
        let m = new_pos.len();
        let built = |workers: Option<&Workers>| {
            NeighbourList::build(
                &new_pos,
                &new_r,
                &vec![true; m],
                skin,
                Some((&list, &map)),
                workers,
            )
        };
        let new = built(None);
        // every pair still in the list has its history, and no other pair has one
        let mut carried = 0;
        for i in 0..n {
            for k in list.start[i] as usize..list.start[i + 1] as usize {
                let (Some(a), Some(b)) = (map[i], map[list.partner[k] as usize]) else {
                    continue;
                };
                let row = &new.partner
                    [new.start[a as usize] as usize..new.start[a as usize + 1] as usize];
                let kk = new.start[a as usize] as usize + row.binary_search(&b).unwrap();
                assert_eq!(new.shear[kk], list.shear[k]);
                carried += (list.shear[k] != Vector3::zeros()) as usize;
            }
        }
        let nonzero = new.shear.iter().filter(|s| **s != Vector3::zeros()).count();
        assert_eq!(nonzero, carried);
        assert!(carried > 1000, "{carried}");
        // the same as the history found by key, and on two threads
        let mut by_key = new.clone();
        by_key.shear.iter_mut().for_each(|s| *s = Vector3::zeros());
        by_key.carry_by_key(&list, &map);
        assert_eq!(by_key.shear, new.shear);
        let workers = Workers::new(2).unwrap();
        assert_eq!(built(Some(&workers)).shear, new.shear);
    }
}
