//! The soft-sphere engine's mesh walls: each grain's candidate triangles (found at each list
//! rebuild), its contacts with them (the same law and accounts as an analytic wall's, with the
//! tangential history carried across edges) and the loads the grains put on the triangles.

use nalgebra::Vector3;

use super::SoftSphere;
use super::forces::{ContactSums, Env, GrainView, Reaction, wall_contact};
use super::neighbours::chunk_len;
use crate::physics::contact::ContactLaw;
use crate::physics::mesh::{MAX_MESH_CONTACTS, MeshShear};
use crate::physics::walls::Wall;

/// Each grain's candidate triangles of one mesh: those within reach at the last list rebuild,
/// ascending, `tri[start[i]..start[i + 1]]`.
#[derive(Debug, Clone, Default)]
pub(super) struct Candidates {
    start: Vec<u32>,
    tri: Vec<u32>,
}

impl Candidates {
    #[inline]
    pub(super) fn of(&self, i: usize) -> &[u32] {
        match self.start.get(i + 1) {
            Some(&end) => &self.tri[self.start[i] as usize..end as usize],
            None => &[],
        }
    }
}

/// The force of one mesh contact on its grain \[N\], for the loads on the triangles.
#[derive(Debug, Clone, Copy)]
pub(super) struct MeshHit {
    mesh: u32,
    tri: u32,
    f: Vector3<f64>,
}

/// What the grains put on the triangles of one mesh wall. A contact at an edge or a vertex
/// loads the triangle that counted it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshLoads {
    /// force of the grains on each triangle in the last force pass \[N\]
    pub force: Vec<Vector3<f64>>,
    /// sum of `force * dt` over the steps since the last [`SoftSphere::reset_mesh_loads`] \[N s\]
    pub impulse: Vec<Vector3<f64>>,
    /// time over which `impulse` was summed \[s\]
    pub time: f64,
}

impl MeshLoads {
    /// The time-averaged force on each triangle since the last reset (the last pass's, if no
    /// time has passed) \[N\].
    pub fn mean_force(&self) -> Vec<Vector3<f64>> {
        if self.time > 0.0 {
            self.impulse.iter().map(|j| j / self.time).collect()
        } else {
            self.force.clone()
        }
    }
}

/// The contacts of one grain with mesh `m` (wall `w`) among its candidate triangles, with the
/// same law and accounts as an analytic wall's. The history of each contact is the one kept for
/// its triangle, else (the contact has moved on to a neighbouring triangle, across an edge)
/// that of an adjacent triangle no other contact claims, so that a grain sliding over a mesh
/// keeps its tangential spring.
#[allow(clippy::too_many_arguments)]
pub(super) fn mesh_forces<L: ContactLaw>(
    law: &L,
    env: &Env,
    (m, w): (usize, usize),
    cand: &[u32],
    (xi, ri, vi, mi, wi): GrainView,
    hist: &mut Vec<MeshShear>,
    o: &mut Reaction,
    sums: &mut ContactSums,
    hits: &mut Vec<MeshHit>,
) {
    let mw = &env.meshes[m];
    let mv = &env.motion[w];
    let set = mw.contacts(&(xi - mv.offset), ri, cand);
    if set.is_empty() && hist.is_empty() {
        return;
    }
    let none = MeshShear {
        tri: u32::MAX,
        shear: Vector3::zeros(),
    };
    let mut old = [none; MAX_MESH_CONTACTS];
    let n_old = hist.len().min(MAX_MESH_CONTACTS);
    old[..n_old].copy_from_slice(&hist[..n_old]);
    hist.clear();
    let mut claimed = [false; MAX_MESH_CONTACTS];
    let mut shear: [Option<Vector3<f64>>; MAX_MESH_CONTACTS] = [None; MAX_MESH_CONTACTS];
    for (k, c) in set.iter().enumerate() {
        if let Some(j) = old[..n_old].iter().position(|h| h.tri == c.tri) {
            claimed[j] = true;
            shear[k] = Some(old[j].shear);
        }
    }
    for (k, c) in set.iter().enumerate() {
        if shear[k].is_none()
            && let Some(j) =
                (0..n_old).find(|&j| !claimed[j] && mw.mesh.adjacent(old[j].tri, c.tri))
        {
            claimed[j] = true;
            shear[k] = Some(old[j].shear);
        }
    }
    for (k, wc) in set.iter().enumerate() {
        let mut s = shear[k].unwrap_or_else(Vector3::zeros);
        let grain = (xi, ri, vi, mi, wi);
        let at = (wc.point, wc.normal, wc.overlap);
        let f = wall_contact(law, env, w, grain, at, &mut s, o, sums);
        hist.push(MeshShear {
            tri: wc.tri,
            shear: s,
        });
        hits.push(MeshHit {
            mesh: m as u32,
            tri: wc.tri,
            f,
        });
    }
}

impl SoftSphere {
    /// The loads on the triangles of mesh `m` (`Setup::meshes\[m\]`).
    pub fn mesh_loads(&self, m: usize) -> Option<&MeshLoads> {
        self.mesh_loads.get(m)
    }

    /// Starts the time averages of the loads on the meshes' triangles afresh.
    pub fn reset_mesh_loads(&mut self) {
        for l in &mut self.mesh_loads {
            l.impulse.iter_mut().for_each(|j| *j = Vector3::zeros());
            l.time = 0.0;
        }
    }

    /// The mesh contacts' forces of the last pass onto the triangles (in chunk order, then
    /// grain order: the same sums on any number of threads); a step (`kick`) adds them to the
    /// time averages.
    pub(super) fn collect_mesh_loads(&mut self, kick: bool) {
        for l in &mut self.mesh_loads {
            l.force.iter_mut().for_each(|f| *f = Vector3::zeros());
        }
        for hits in &self.mesh_hits {
            for h in hits {
                self.mesh_loads[h.mesh as usize].force[h.tri as usize] -= h.f;
            }
        }
        if kick {
            let dt = self.setup.dt;
            for l in &mut self.mesh_loads {
                for (j, f) in l.impulse.iter_mut().zip(&l.force) {
                    *j += f * dt;
                }
                l.time += dt;
            }
        }
    }

    /// Finds each grain's candidate triangles of every mesh: those within its radius plus
    /// `extra` of its centre, seen from the mesh's wall where it stands now.
    pub(super) fn build_mesh_candidates(&mut self, extra: f64) {
        let st = &self.state;
        let n = st.pos.len();
        let ch = chunk_len(n);
        let mut out = Vec::with_capacity(self.setup.meshes.len());
        for (m, mw) in self.setup.meshes.iter().enumerate() {
            let offset = self
                .setup
                .walls
                .iter()
                .position(|w| *w == Wall::Mesh { index: m })
                .map_or(Vector3::zeros(), |w| st.wall_motion[w].offset);
            let (pos, radius, alive) = (&st.pos, &st.radius, &st.alive);
            let chunk = |c: usize| {
                let mut counts = Vec::with_capacity(ch);
                let mut tri = Vec::new();
                let mut buf = Vec::new();
                for i in c * ch..((c + 1) * ch).min(n) {
                    if alive[i] {
                        mw.mesh
                            .near(&(pos[i] - offset), radius[i] + extra, &mut buf);
                        tri.extend_from_slice(&buf);
                        counts.push(buf.len() as u32);
                    } else {
                        counts.push(0);
                    }
                }
                (counts, tri)
            };
            let parts: Vec<(Vec<u32>, Vec<u32>)> = match &self.pool {
                Some(p) => p.map((0..n.div_ceil(ch)).collect(), chunk),
                None => (0..n.div_ceil(ch)).map(chunk).collect(),
            };
            let mut cand = Candidates {
                start: Vec::with_capacity(n + 1),
                tri: Vec::new(),
            };
            cand.start.push(0);
            for (counts, tri) in parts {
                for c in counts {
                    let last = *cand.start.last().expect("starts with 0");
                    cand.start.push(last + c);
                }
                cand.tri.extend(tri);
            }
            out.push(cand);
        }
        self.mesh_cand = out;
    }
}
