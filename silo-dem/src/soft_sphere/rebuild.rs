//! The Verlet list's rebuild and the removal of grains: a rebuild drops the removed grains from
//! the arrays, renumbers the grains in space every [`SORT_EVERY`]-th time ([`spatial_order`]),
//! builds the list afresh (carrying the pair histories over), and finds which walls and mesh
//! triangles each grain may reach until the next one; a removed grain is parked far from
//! everything until then.

use nalgebra::Vector3;

use super::SoftSphere;
use super::neighbours::chunk_len;
use super::team::Workers;
use crate::backend::NeighbourList;
use crate::physics::walls::Wall;

/// Where a removed grain is parked, far from everything, until the next list rebuild drops it.
const PARKING: f64 = 1.0e6;

/// Grains fewer than this keep their numbering at a rebuild: their arrays fit in a core's
/// cache, where the order of the grains costs nothing.
pub const SORT_MIN: usize = 1024;

/// Every this many list rebuilds (counting from the first), a system of [`SORT_MIN`] grains or
/// more is renumbered in space ([`spatial_order`]). The flow mixes the grains over hundreds of
/// milliseconds and a rebuild comes every few: renumbering at every rebuild would only cost.
pub const SORT_EVERY: u64 = 16;

/// The runs of grains a rebuild moves down in place, as (first old index, first new index,
/// grains), or `None` where it renumbers them (see [`SoftSphere::rebuild`]).
type Runs = Option<Vec<(usize, usize, usize)>>;

/// `f(i, &mut v[i])` for every element of a per-grain array, chunk by chunk ([`chunk_len`]), on
/// the workers if any.
fn per_chunk<T: Send>(pool: Option<&Workers>, v: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
    let ch = chunk_len(v.len());
    let chunk = |(c, part): (usize, &mut [T])| {
        for (l, x) in part.iter_mut().enumerate() {
            f(c * ch + l, x);
        }
    };
    let parts = v.chunks_mut(ch).enumerate();
    match pool {
        Some(p) => {
            p.map(parts.collect(), chunk);
        }
        None => parts.for_each(chunk),
    }
}

/// The grains still in the simulation in the order a rebuild gives them. With `sort` and
/// [`SORT_MIN`] grains or more: by cells of two largest radii, layer by layer from the bottom
/// (z, then y, then x; ties by index), so that a grain's partners lie close to it in the arrays
/// and mostly in its own chunk, whatever mixing the flow has done since the grains were
/// numbered. Otherwise in index order. It depends on the positions alone (not on the threads),
/// so runs stay bitwise identical on any number of threads and through a resume.
pub fn spatial_order(
    pos: &[Vector3<f64>],
    radius: &[f64],
    alive: &[bool],
    sort: bool,
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..pos.len()).filter(|&i| alive[i]).collect();
    if !sort || order.len() < SORT_MIN {
        return order;
    }
    let h = 2.0 * order.iter().map(|&i| radius[i]).fold(0.0, f64::max);
    let mut low = Vector3::repeat(f64::INFINITY);
    for &i in &order {
        low = low.inf(&pos[i]);
    }
    let cell = |x: f64, l: f64| ((x - l) / h).floor().clamp(0.0, 2.0e6) as u64;
    let mut keyed: Vec<(u64, usize)> = order
        .iter()
        .map(|&i| {
            let p = pos[i];
            let key = (cell(p.z, low.z) << 42) | (cell(p.y, low.y) << 21) | cell(p.x, low.x);
            (key, i)
        })
        .collect();
    keyed.sort_unstable();
    order.clear();
    order.extend(keyed.into_iter().map(|(_, i)| i));
    order
}

impl SoftSphere {
    /// Rebuilds the Verlet list, dropping removed grains from the arrays: the rest keep their
    /// order, or at every [`SORT_EVERY`]-th rebuild of a large system take the space order of
    /// [`spatial_order`] (the indices change, the ids do not).
    pub fn rebuild(&mut self) {
        let st = &mut self.state;
        let n = st.pos.len();
        let order = spatial_order(
            &st.pos,
            &st.radius,
            &st.alive,
            st.rebuilds % SORT_EVERY == 0,
        );
        let mut map: Vec<Option<u32>> = vec![None; n];
        for (new, &old) in order.iter().enumerate() {
            map[old] = Some(new as u32);
        }
        if order.len() != n || order.iter().enumerate().any(|(k, &i)| k != i) {
            // grains that only drop out keep their order: the runs of grains between those
            // gone move down into place, each after the runs before it (order[k] >= k)
            let runs = order.windows(2).all(|w| w[0] < w[1]).then(|| {
                let mut runs: Vec<(usize, usize, usize)> = Vec::new();
                for (k, &i) in order.iter().enumerate() {
                    match runs.last_mut() {
                        Some((from, to, len)) if *from + *len == i && *to + *len == k => *len += 1,
                        _ => runs.push((i, k, 1)),
                    }
                }
                runs
            });
            // v[k * per..(k + 1) * per] = old v[order[k] * per..], for `per` values a grain
            fn gather<T: Copy>(v: &mut Vec<T>, order: &[usize], per: usize, runs: &Runs) {
                match runs {
                    Some(runs) => {
                        for &(from, to, len) in runs {
                            v.copy_within(from * per..(from + len) * per, to * per);
                        }
                        v.truncate(order.len() * per);
                    }
                    None => {
                        *v = order
                            .iter()
                            .flat_map(|&i| &v[i * per..(i + 1) * per])
                            .copied()
                            .collect()
                    }
                }
            }
            gather(&mut st.pos, &order, 1, &runs);
            gather(&mut st.vel, &order, 1, &runs);
            gather(&mut st.omega, &order, 1, &runs);
            gather(&mut st.force, &order, 1, &runs);
            gather(&mut st.torque, &order, 1, &runs);
            gather(&mut st.radius, &order, 1, &runs);
            gather(&mut st.mass, &order, 1, &runs);
            gather(&mut st.id, &order, 1, &runs);
            let nw = self.setup.walls.len();
            gather(&mut st.wall_shear, &order, nw, &runs);
            let nm = self.setup.meshes.len();
            if nm > 0 {
                let mut old = std::mem::take(&mut st.mesh_shear);
                st.mesh_shear = order
                    .iter()
                    .flat_map(|&i| (0..nm).map(move |m| i * nm + m))
                    .map(|k| std::mem::take(&mut old[k]))
                    .collect();
            }
            st.alive.clear();
            st.alive.resize(order.len(), true);
        }
        let old = std::mem::take(&mut st.list);
        let (pos, radius, alive, skin) = (&st.pos, &st.radius, &st.alive, self.setup.skin);
        st.list = NeighbourList::build(
            pos,
            radius,
            alive,
            skin,
            (!old.start.is_empty()).then_some((&old, map.as_slice())),
            self.pool.as_deref(),
        );
        let reach = self.setup.skin;
        for m in st.wall_motion.iter_mut() {
            m.travel = 0.0;
        }
        if !self.setup.meshes.is_empty() {
            self.build_mesh_candidates(reach);
        }
        let st = &mut self.state;
        let motion = &st.wall_motion;
        let cand = &self.mesh_cand;
        let (pos, radius, alive) = (&st.pos, &st.radius, &st.alive);
        let walls = &self.setup.walls;
        st.wall_near.resize(pos.len(), 0);
        per_chunk(self.pool.as_deref(), &mut st.wall_near, |i, bits| {
            *bits = 0;
            if alive[i] {
                for (w, wall) in walls.iter().enumerate() {
                    let near = match *wall {
                        Wall::Mesh { index } => !cand[index].of(i).is_empty(),
                        _ => wall.near(&(pos[i] - motion[w].offset), radius[i] + reach),
                    };
                    if near {
                        *bits |= 1 << w;
                    }
                }
            }
        });
        st.dirty = false;
        st.rebuilds += 1;
        self.touched_valid = false;
        self.refresh_inverse();
    }

    /// Recomputes 1/m and 1/I = 5 / (2 m r^2) of every grain, and the packed copies.
    pub(super) fn refresh_inverse(&mut self) {
        let st = &self.state;
        let n = st.pos.len();
        let pool = self.pool.as_deref();
        self.xr.resize(n, [0.0; 4]);
        per_chunk(pool, &mut self.xr, |i, xr| {
            let p = st.pos[i];
            *xr = [p.x, p.y, p.z, st.radius[i]];
        });
        self.vw.resize(n, [0.0; 8]);
        per_chunk(pool, &mut self.vw, |i, vw| {
            let (v, w) = (st.vel[i], st.omega[i]);
            *vw = [v.x, v.y, v.z, st.mass[i], w.x, w.y, w.z, 0.0];
        });
        self.inverse.resize(n, (0.0, 0.0));
        per_chunk(pool, &mut self.inverse, |i, inverse| {
            let inv_m = 1.0 / st.mass[i];
            *inverse = (inv_m, 2.5 * inv_m / (st.radius[i] * st.radius[i]));
        });
    }

    /// Removes grain `i` from the simulation now (parks it far away until the next rebuild).
    pub fn remove(&mut self, i: usize) {
        let st = &mut self.state;
        if !st.alive[i] {
            return;
        }
        let m = st.mass[i];
        let r = st.radius[i];
        let inertia = 0.4 * m * r * r;
        st.accounts.removed_kinetic +=
            0.5 * m * st.vel[i].norm_squared() + 0.5 * inertia * st.omega[i].norm_squared();
        st.accounts.removed_mass += m;
        st.accounts.removed += 1;
        st.alive[i] = false;
        st.pos[i] = Vector3::new(PARKING + 10.0 * st.id[i] as f64, PARKING, PARKING);
        if let Some(xr) = self.xr.get_mut(i) {
            xr[0] = st.pos[i].x;
            xr[1] = PARKING;
            xr[2] = PARKING;
        }
        st.vel[i] = Vector3::zeros();
        st.omega[i] = Vector3::zeros();
        st.force[i] = Vector3::zeros();
        st.torque[i] = Vector3::zeros();
        let nw = self.setup.walls.len();
        for w in 0..nw {
            st.wall_shear[i * nw + w] = Vector3::zeros();
        }
        let nm = self.setup.meshes.len();
        for m in 0..nm {
            st.mesh_shear[i * nm + m].clear();
        }
    }

    /// Puts a removed grain back at `x` at rest (the list is rebuilt before the next step).
    pub fn revive(&mut self, i: usize, x: Vector3<f64>) {
        let st = &mut self.state;
        debug_assert!(!st.alive[i]);
        st.alive[i] = true;
        st.pos[i] = x;
        st.accounts.reinserted += 1;
        st.dirty = true;
    }
}
