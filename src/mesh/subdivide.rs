//! Uniform 1-to-4 subdivision: the same surface with four times the triangles.
//!
//! Used to scale a map to a given triangle count for memory and speed measurements (a real
//! photogrammetry export of the same area has that many triangles); the geometry, texture
//! coordinates, vertex colours and materials are preserved exactly (midpoints are linear).

use super::Mesh;
use std::collections::HashMap;

/// Midpoint index of the edge (a, b) in `store`, created once per edge.
fn midpoint<T: Copy>(cache: &mut HashMap<(u32, u32), u32>, store: &mut Vec<T>, a: u32, b: u32, mix: impl Fn(T, T) -> T) -> u32 {
    let key = if a < b { (a, b) } else { (b, a) };
    *cache.entry(key).or_insert_with(|| {
        let m = mix(store[a as usize], store[b as usize]);
        store.push(m);
        (store.len() - 1) as u32
    })
}

impl Mesh {
    /// Each triangle split into four at its edge midpoints (shared edges share the midpoint, so
    /// the surface stays watertight where it was). Vertex indices must be valid (a loaded mesh's are).
    pub fn subdivided(&self) -> Mesh {
        let mut m = self.clone();
        let nt = self.triangles.len();
        m.triangles = Vec::with_capacity(nt * 4);
        let has_colors = !self.colors.is_empty();
        let has_uv = !self.tri_texcoords.is_empty();
        if has_uv {
            m.tri_texcoords = Vec::with_capacity(nt * 4);
        }
        if !self.tri_material.is_empty() {
            m.tri_material = Vec::with_capacity(nt * 4);
        }
        let mut pos_mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut uv_mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mix3 = |a: [f32; 3], b: [f32; 3]| [(a[0] + b[0]) * 0.5, (a[1] + b[1]) * 0.5, (a[2] + b[2]) * 0.5];
        let mix2 = |a: [f32; 2], b: [f32; 2]| [(a[0] + b[0]) * 0.5, (a[1] + b[1]) * 0.5];
        let mixc = |a: [u8; 3], b: [u8; 3]| [((a[0] as u16 + b[0] as u16) / 2) as u8, ((a[1] as u16 + b[1] as u16) / 2) as u8, ((a[2] as u16 + b[2] as u16) / 2) as u8];
        let split = |t: [u32; 3], ab: u32, bc: u32, ca: u32| [[t[0], ab, ca], [ab, t[1], bc], [ca, bc, t[2]], [ab, bc, ca]];
        // a new position midpoint gets its colour midpoint at the same index
        let mut pos_mid_of = |m: &mut Mesh, a: u32, b: u32| -> u32 {
            let n0 = m.positions.len();
            let i = midpoint(&mut pos_mid, &mut m.positions, a, b, mix3);
            if has_colors && m.positions.len() > n0 {
                let c = mixc(m.colors[a as usize], m.colors[b as usize]);
                m.colors.push(c);
            }
            i
        };
        for (k, &t) in self.triangles.iter().enumerate() {
            let ab = pos_mid_of(&mut m, t[0], t[1]);
            let bc = pos_mid_of(&mut m, t[1], t[2]);
            let ca = pos_mid_of(&mut m, t[2], t[0]);
            m.triangles.extend(split(t, ab, bc, ca));
            if has_uv {
                let u = self.tri_texcoords[k];
                let uab = midpoint(&mut uv_mid, &mut m.texcoords, u[0], u[1], mix2);
                let ubc = midpoint(&mut uv_mid, &mut m.texcoords, u[1], u[2], mix2);
                let uca = midpoint(&mut uv_mid, &mut m.texcoords, u[2], u[0], mix2);
                m.tri_texcoords.extend(split(u, uab, ubc, uca));
            }
            if let Some(&mat) = self.tri_material.get(k) {
                m.tri_material.extend([mat; 4]);
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn area(m: &Mesh) -> f64 {
        m.triangles
            .iter()
            .map(|t| {
                let p = |i: u32| m.world_vertex(i as usize);
                let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .sum()
    }

    #[test]
    fn mesh_subdivision_keeps_surface_uvs_colours_and_shares_midpoints() {
        // two triangles sharing an edge: a unit square with UVs and colours
        let m = Mesh {
            origin: Vector3::new(1e6, 2e6, 10.0),
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            texcoords: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            tri_texcoords: vec![[0, 1, 2], [0, 2, 3]],
            colors: vec![[0, 0, 0], [200, 0, 0], [200, 200, 0], [0, 200, 0]],
            tri_material: vec![0, 1],
            ..Mesh::default()
        };
        let s = m.subdivided();
        assert_eq!(s.triangles.len(), 8);
        assert_eq!(s.tri_texcoords.len(), 8);
        assert_eq!(s.tri_material, vec![0, 0, 0, 0, 1, 1, 1, 1]);
        // 4 corners + 5 edge midpoints (the diagonal's is shared)
        assert_eq!(s.positions.len(), 9);
        assert_eq!(s.colors.len(), 9);
        assert_eq!(s.texcoords.len(), 9);
        assert!((area(&s) - area(&m)).abs() < 1e-9);
        // the centre of the square is the shared midpoint, with the mean colour and UV
        let c = s.positions.iter().position(|p| *p == [0.5, 0.5, 0.0]).unwrap();
        assert_eq!(s.colors[c], [100, 100, 0]);
        // UVs stay affine in the position: u = x, v = y for this square
        for (t, u) in s.triangles.iter().zip(&s.tri_texcoords) {
            for k in 0..3 {
                let p = s.positions[t[k] as usize];
                assert_eq!(s.texcoords[u[k] as usize], [p[0], p[1]]);
            }
        }
        assert_eq!(s.subdivided().triangles.len(), 32);
    }
}
