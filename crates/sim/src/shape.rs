//! Object geometry: one description gives both the physics collider and the render mesh,
//! so what the camera sees is exactly what the gripper touches.

use rapier3d::prelude::*;

/// Triangles in an object's own frame (the rigid body's frame).
#[derive(Clone, Debug, Default)]
pub struct RenderMesh {
    pub vertices: Vec<Vector>,
    pub triangles: Vec<[u32; 3]>,
}

impl RenderMesh {
    fn append(&mut self, pose: &Pose, vertices: Vec<Vector>, triangles: Vec<[u32; 3]>) {
        let base = self.vertices.len() as u32;
        self.vertices.extend(vertices.into_iter().map(|v| pose.transform_point(v)));
        self.triangles.extend(triangles.into_iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }
}

/// Tessellation of round shapes for rendering. 32 segments keep a cylinder's rendered
/// height within r·(1 − cos(π/32)) ≈ 0.5 % of r of the true surface (0.15 mm at r = 3 cm).
const ROUND_SEGMENTS: u32 = 32;

/// One convex piece of an object, in the object's frame.
#[derive(Clone, Debug)]
pub struct Part {
    pub pose: Pose,
    pub shape: SharedShape,
}

/// A whole object: a named union of convex parts.
#[derive(Clone, Debug)]
pub struct ObjectShape {
    pub name: String,
    pub parts: Vec<Part>,
}

impl ObjectShape {
    pub fn single(name: impl Into<String>, shape: SharedShape) -> Self {
        ObjectShape { name: name.into(), parts: vec![Part { pose: Pose::IDENTITY, shape }] }
    }

    /// The collider shape: the part itself when there is one part at the origin, else a compound.
    pub fn collider_shape(&self) -> SharedShape {
        if self.parts.len() == 1 && self.parts[0].pose == Pose::IDENTITY {
            return self.parts[0].shape.clone();
        }
        SharedShape::compound(self.parts.iter().map(|p| (p.pose, p.shape.clone())).collect())
    }

    /// Triangle mesh of the object's surface, for the rasteriser.
    pub fn render_mesh(&self) -> RenderMesh {
        let mut mesh = RenderMesh::default();
        for part in &self.parts {
            let s = part.shape.as_ref();
            let (v, t) = if let Some(c) = s.as_cuboid() {
                c.to_trimesh()
            } else if let Some(c) = s.as_cylinder() {
                c.to_trimesh(ROUND_SEGMENTS)
            } else if let Some(c) = s.as_capsule() {
                c.to_trimesh(ROUND_SEGMENTS, ROUND_SEGMENTS / 2)
            } else if let Some(b) = s.as_ball() {
                b.to_trimesh(ROUND_SEGMENTS, ROUND_SEGMENTS / 2)
            } else if let Some(h) = s.as_convex_polyhedron() {
                h.to_trimesh()
            } else {
                // The constructors in this crate only make the shapes above.
                unreachable!("object parts are cuboids, cylinders, capsules, balls or hulls")
            };
            mesh.append(&part.pose, v, t);
        }
        mesh
    }

    /// Axis-aligned bounds of all parts in the object frame, (min, max).
    pub fn local_aabb(&self) -> (Vector, Vector) {
        let mut lo = Vector::splat(f32::INFINITY);
        let mut hi = Vector::splat(f32::NEG_INFINITY);
        for p in &self.parts {
            let a = p.shape.compute_aabb(&p.pose);
            lo = lo.min(a.mins);
            hi = hi.max(a.maxs);
        }
        (lo, hi)
    }

    /// The same object scaled by `factor` about its origin; None unless every part is a
    /// convex hull (what the mesh loader makes; only mesh objects are rescaled at a drop).
    pub fn scaled(&self, factor: f32) -> Option<Self> {
        let parts = self
            .parts
            .iter()
            .map(|p| {
                let pts: Vec<Vector> = p.shape.as_convex_polyhedron()?.points().iter().map(|v| *v * factor).collect();
                let pose = Pose { translation: p.pose.translation * factor, ..p.pose };
                Some(Part { pose, shape: SharedShape::convex_hull(&pts)? })
            })
            .collect::<Option<Vec<_>>>()?;
        Some(ObjectShape { name: self.name.clone(), parts })
    }

    /// The same object turned by `rotation` about its origin.
    pub fn rotated(mut self, rotation: Rotation) -> Self {
        let r = Pose::from_rotation(rotation);
        for p in &mut self.parts {
            p.pose = r * p.pose;
        }
        self
    }
}
