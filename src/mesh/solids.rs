//! Closed solids in a mesh: the connected parts whose surface is closed and consistently wound
//! (a tree crown modelled as a blob, a building block with its floor), and which way each faces.
//!
//! A camera can stand inside such a solid: a phone under a tree whose crown the aerial mesh
//! models as a blob down to the ground. Every ray from there stops on the inside of the blob, and
//! the render shows nothing of the street the photo sees. Knowing each solid's inside, the
//! renderer lets a ray that meets a solid's wall from within pass on; rays from outside are
//! untouched, so the test is exact for closed parts and never alters an open surface (a terrain
//! sheet, a façade without its back), whose inside is not defined.

use super::Mesh;
use nalgebra::Vector3;

/// Per triangle: `1` when it belongs to a closed solid wound outward (its geometric normal
/// `(p1 − p0) × (p2 − p0)` points out, so a ray with `n · d > 0` leaves the solid), `-1` when the
/// solid is wound inward (`n · d < 0` leaves it), `0` when it is part of no closed solid.
///
/// A part is a closed solid when, with vertices welded by exact position, every edge of it is
/// shared by exactly two of its triangles, traversed once each way (closed and consistently
/// wound), and it encloses a volume. Degenerate triangles count as part of their component.
/// Runs in O(n log n) in the number of triangles.
pub fn closed_solid_sides(mesh: &Mesh) -> Vec<i8> {
    let n = mesh.triangles.len();
    if n == 0 {
        return Vec::new();
    }
    let weld = weld_by_position(&mesh.positions);
    let tri = |t: usize| -> [u32; 3] {
        let [a, b, c] = mesh.triangles[t];
        [weld[a as usize], weld[b as usize], weld[c as usize]]
    };
    // Components over welded vertices.
    let mut dsu = Dsu::new(weld.iter().copied().max().map_or(0, |m| m as usize + 1));
    for t in 0..n {
        let [a, b, c] = tri(t);
        dsu.union(a, b);
        dsu.union(a, c);
    }
    // Directed edges sorted by their undirected key: a closed, consistent surface has every key
    // exactly twice, once in each direction.
    let mut edges: Vec<(u64, bool, u32)> = Vec::with_capacity(3 * n);
    for t in 0..n {
        let v = tri(t);
        for k in 0..3 {
            let (a, b) = (v[k], v[(k + 1) % 3]);
            let key = (a.min(b) as u64) << 32 | a.max(b) as u64;
            edges.push((key, a < b, t as u32));
        }
    }
    edges.sort_unstable_by_key(|e| e.0);
    let roots: Vec<u32> = (0..n).map(|t| dsu.find(tri(t)[0])).collect();
    // Components with an edge that is not closed and consistent.
    let mut open = vec![false; dsu.parent.len()];
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j].0 == edges[i].0 {
            j += 1;
        }
        let good = j - i == 2 && edges[i].1 != edges[i + 1].1;
        if !good {
            for e in &edges[i..j] {
                open[roots[e.2 as usize] as usize] = true;
            }
        }
        i = j;
    }
    // Signed volume of each closed component (divergence theorem, relative to its root, one of
    // its own vertices, so that the products stay small).
    let mut volume = vec![0f64; dsu.parent.len()];
    let mut scale = vec![0f64; dsu.parent.len()];
    let p = |i: u32| {
        let q = mesh.positions[i as usize];
        Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64)
    };
    for (t, &r) in roots.iter().enumerate() {
        if open[r as usize] {
            continue;
        }
        let o = p(r);
        let [a, b, c] = mesh.triangles[t];
        let det = (p(a) - o).dot(&(p(b) - o).cross(&(p(c) - o)));
        volume[r as usize] += det / 6.0;
        scale[r as usize] += det.abs() / 6.0;
    }
    (0..n)
        .map(|t| {
            let r = roots[t] as usize;
            // A closed surface that encloses next to nothing (two triangles back to back) has no
            // inside to leave.
            if open[r] || volume[r].abs() <= 1e-6 * scale[r].max(f64::MIN_POSITIVE) {
                0
            } else if volume[r] > 0.0 {
                1
            } else {
                -1
            }
        })
        .collect()
}

/// Vertex ids with vertices at bit-identical positions merged (meshes split vertices where their
/// texture coordinates or tiles are cut, which would otherwise open every seam).
fn weld_by_position(positions: &[[f32; 3]]) -> Vec<u32> {
    let key = |p: &[f32; 3]| {
        // +0 and −0 are one position.
        let b = |x: f32| if x == 0.0 { 0u32 } else { x.to_bits() };
        (b(p[0]), b(p[1]), b(p[2]))
    };
    let mut order: Vec<u32> = (0..positions.len() as u32).collect();
    order.sort_unstable_by_key(|&i| key(&positions[i as usize]));
    let mut weld = vec![0u32; positions.len()];
    let mut first = 0usize;
    for k in 0..order.len() {
        if k > 0 && key(&positions[order[k] as usize]) != key(&positions[order[k - 1] as usize]) {
            first = k;
        }
        weld[order[k] as usize] = order[first];
    }
    weld
}

/// Union–find with path halving.
struct Dsu {
    parent: Vec<u32>,
}

impl Dsu {
    fn new(n: usize) -> Dsu {
        Dsu { parent: (0..n as u32).collect() }
    }
    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let g = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = g;
            x = g;
        }
        x
    }
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[rb as usize] = ra;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube, 12 triangles wound outward; `flip` winds it inward.
    fn cube(offset: f32, flip: bool) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let v: Vec<[f32; 3]> = (0..8).map(|i| [offset + (i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32]).collect();
        // Faces as quads (outward, counter-clockwise seen from outside).
        let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let mut t = Vec::new();
        for q in quads {
            t.push([q[0], q[1], q[2]]);
            t.push([q[0], q[2], q[3]]);
        }
        if flip {
            for x in &mut t {
                x.swap(1, 2);
            }
        }
        (v, t)
    }

    fn mesh(parts: &[(Vec<[f32; 3]>, Vec<[u32; 3]>)]) -> Mesh {
        let mut m = Mesh::default();
        for (v, t) in parts {
            let base = m.positions.len() as u32;
            m.positions.extend_from_slice(v);
            m.triangles.extend(t.iter().map(|x| [x[0] + base, x[1] + base, x[2] + base]));
        }
        m
    }

    #[test]
    fn outward_inward_and_open_parts() {
        let (v, mut t) = cube(5.0, false);
        t.truncate(10); // a box without its last face: open
        let m = mesh(&[cube(0.0, false), cube(2.0, true), (v, t)]);
        let s = closed_solid_sides(&m);
        assert_eq!(&s[0..12], &[1; 12]);
        assert_eq!(&s[12..24], &[-1; 12]);
        assert_eq!(&s[24..34], &[0; 10]);
    }

    #[test]
    fn split_vertices_are_welded_and_a_flipped_face_opens_the_solid() {
        // Every triangle with its own three vertices (a triangle soup): still one closed solid.
        let (v, t) = cube(0.0, false);
        let soup: Vec<[f32; 3]> = t.iter().flat_map(|x| x.map(|i| v[i as usize])).collect();
        let tris: Vec<[u32; 3]> = (0..t.len() as u32).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        let m = mesh(&[(soup, tris)]);
        assert_eq!(closed_solid_sides(&m), vec![1; 12]);
        // One triangle wound the other way: the winding is inconsistent, so no side is trusted.
        let mut m2 = m;
        m2.triangles[3].swap(1, 2);
        assert_eq!(closed_solid_sides(&m2), vec![0; 12]);
    }

    #[test]
    fn empty_mesh_has_no_sides() {
        assert!(closed_solid_sides(&Mesh::default()).is_empty());
    }
}
