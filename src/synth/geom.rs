//! Accumulates triangles with texture coordinates and per-triangle material and owner tags,
//! and turns the result into a [`crate::mesh::Mesh`].

use crate::mesh::{Material, Mesh, TextureImage};
use nalgebra::Vector3;

/// Which texture a triangle samples (resolved to material indices at the end).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Tex {
    /// Ground tile k.
    Ground(u16),
    /// Facade/roof atlas page k.
    Atlas(u16),
    /// The props atlas.
    Props,
}

/// What a triangle belongs to (for tests and the MAP simplification).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Owner {
    Ground,
    /// Building by index.
    Building(u32),
    Tree,
    /// Small street furniture (dropped from the MAP).
    Small,
    /// Cars and rooftop units (kept, simplified).
    Large,
}

/// A growing triangle soup with shared positions and separately indexed UVs.
#[derive(Clone, Debug, Default)]
pub struct Builder {
    pub pos: Vec<[f64; 3]>,
    pub uv: Vec<[f32; 2]>,
    pub tris: Vec<[u32; 3]>,
    pub tri_uv: Vec<[u32; 3]>,
    pub tri_tex: Vec<Tex>,
    pub tri_owner: Vec<Owner>,
}

impl Builder {
    /// Adds a vertex, returns its index.
    pub fn v(&mut self, p: [f64; 3]) -> u32 {
        self.pos.push(p);
        (self.pos.len() - 1) as u32
    }

    /// Adds a texture coordinate, returns its index.
    pub fn t(&mut self, uv: [f32; 2]) -> u32 {
        self.uv.push(uv);
        (self.uv.len() - 1) as u32
    }

    /// A triangle from vertex and UV indices; counter-clockwise seen from its front.
    pub fn tri_idx(&mut self, v: [u32; 3], t: [u32; 3], tex: Tex, owner: Owner) {
        self.tris.push(v);
        self.tri_uv.push(t);
        self.tri_tex.push(tex);
        self.tri_owner.push(owner);
    }

    /// A triangle from positions and UVs.
    pub fn tri(&mut self, p: [[f64; 3]; 3], uv: [[f32; 2]; 3], tex: Tex, owner: Owner) {
        let v = [self.v(p[0]), self.v(p[1]), self.v(p[2])];
        let t = [self.t(uv[0]), self.t(uv[1]), self.t(uv[2])];
        self.tri_idx(v, t, tex, owner);
    }

    /// A planar quad p0 p1 p2 p3, counter-clockwise seen from its front.
    pub fn quad(&mut self, p: [[f64; 3]; 4], uv: [[f32; 2]; 4], tex: Tex, owner: Owner) {
        let v = [self.v(p[0]), self.v(p[1]), self.v(p[2]), self.v(p[3])];
        let t = [self.t(uv[0]), self.t(uv[1]), self.t(uv[2]), self.t(uv[3])];
        self.tri_idx([v[0], v[1], v[2]], [t[0], t[1], t[2]], tex, owner);
        self.tri_idx([v[0], v[2], v[3]], [t[0], t[2], t[3]], tex, owner);
    }

    /// A quad subdivided into an `nu × nv` grid (shared vertices), so the MAP's vertex noise
    /// bends the surface like a photogrammetry mesh.
    pub fn grid_quad(
        &mut self,
        p: [[f64; 3]; 4],
        uv: [[f32; 2]; 4],
        nu: usize,
        nv: usize,
        tex: Tex,
        owner: Owner,
    ) {
        let (nu, nv) = (nu.max(1), nv.max(1));
        let lerp3 = |a: [f64; 3], b: [f64; 3], t: f64| {
            [
                a[0] + (b[0] - a[0]) * t,
                a[1] + (b[1] - a[1]) * t,
                a[2] + (b[2] - a[2]) * t,
            ]
        };
        let lerp2 =
            |a: [f32; 2], b: [f32; 2], t: f32| [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t];
        let v0 = self.pos.len() as u32;
        let t0 = self.uv.len() as u32;
        for j in 0..=nv {
            let b = j as f64 / nv as f64;
            for i in 0..=nu {
                let a = i as f64 / nu as f64;
                let bottom = lerp3(p[0], p[1], a);
                let top = lerp3(p[3], p[2], a);
                self.pos.push(lerp3(bottom, top, b));
                let ub = lerp2(uv[0], uv[1], a as f32);
                let ut = lerp2(uv[3], uv[2], a as f32);
                self.uv.push(lerp2(ub, ut, b as f32));
            }
        }
        let row = (nu + 1) as u32;
        for j in 0..nv as u32 {
            for i in 0..nu as u32 {
                let a = j * row + i;
                let q = [a, a + 1, a + 1 + row, a + row];
                self.tri_idx(
                    [v0 + q[0], v0 + q[1], v0 + q[2]],
                    [t0 + q[0], t0 + q[1], t0 + q[2]],
                    tex,
                    owner,
                );
                self.tri_idx(
                    [v0 + q[0], v0 + q[2], v0 + q[3]],
                    [t0 + q[0], t0 + q[2], t0 + q[3]],
                    tex,
                    owner,
                );
            }
        }
    }

    /// Appends another builder.
    pub fn append(&mut self, o: &Builder) {
        let (vo, to) = (self.pos.len() as u32, self.uv.len() as u32);
        self.pos.extend_from_slice(&o.pos);
        self.uv.extend_from_slice(&o.uv);
        for k in 0..o.tris.len() {
            let v = o.tris[k];
            let t = o.tri_uv[k];
            self.tri_idx(
                [v[0] + vo, v[1] + vo, v[2] + vo],
                [t[0] + to, t[1] + to, t[2] + to],
                o.tri_tex[k],
                o.tri_owner[k],
            );
        }
    }

    /// Converts to a mesh in the local frame (origin 0). `textures` are the ground tiles, the
    /// atlas pages and the props atlas, in that order; one material per texture.
    pub fn to_mesh(&self, textures: Vec<TextureImage>, n_ground: usize, n_atlas: usize) -> Mesh {
        let mat_of = |t: Tex| -> u16 {
            match t {
                Tex::Ground(k) => k,
                Tex::Atlas(k) => n_ground as u16 + k,
                Tex::Props => (n_ground + n_atlas) as u16,
            }
        };
        let materials = textures
            .iter()
            .enumerate()
            .map(|(i, t)| Material {
                name: t.name.clone(),
                diffuse: [200, 200, 200],
                texture: Some(i),
            })
            .collect();
        Mesh {
            origin: Vector3::zeros(),
            positions: self
                .pos
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect(),
            triangles: self.tris.clone(),
            texcoords: self.uv.clone(),
            tri_texcoords: self.tri_uv.clone(),
            colors: Vec::new(),
            tri_material: self.tri_tex.iter().map(|t| mat_of(*t)).collect(),
            materials,
            textures,
            georef: None,
            stats: Default::default(),
        }
    }
}
