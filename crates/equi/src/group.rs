//! The finite groups of planar symmetries: cyclic C_n (rotations by multiples of 2π/n) and
//! dihedral D_n (those rotations plus reflections).
//!
//! Coordinates on the plane follow e2cnn and the image convention used throughout symgrasp:
//! for an image indexed `[row, col]` with centre `c`, a point has `x = col - c` (to the right)
//! and `y = c - row` (up the screen). A positive rotation is therefore counter-clockwise as the
//! image is displayed (`torch.rot90(t, 1, [H, W])`).
//!
//! Elements are indexed canonically: for C_n element `k` is the rotation r^k; for D_n element
//! `f * n + k` is `r^k s^f` (first reflect if f = 1, then rotate by 2πk/n). The reflection `s`
//! mirrors the plane across the line through the origin at angle `axis` (default π/2, the
//! vertical axis, as in e2cnn's `FlipRot2dOnR2`): with axis π/2, `s(x, y) = (-x, y)`, i.e. it
//! mirrors image columns.

use crate::error::{EquiError, Result};
use std::f64::consts::PI;
use std::fmt;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GroupKind {
    Cyclic,
    Dihedral,
}

/// A finite subgroup of O(2) acting on the plane.
#[derive(Clone, Debug, PartialEq)]
pub struct Group {
    kind: GroupKind,
    n: usize,
    axis: f64,
}

/// One group element: `r^rot s^flip` (flip is always false in C_n).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Element {
    pub flip: bool,
    pub rot: usize,
}

impl Group {
    /// C_n, n ≥ 1.
    pub fn cyclic(n: usize) -> Result<Group> {
        if n == 0 {
            return Err(EquiError::InvalidGroup("C_n needs n >= 1".into()));
        }
        Ok(Group { kind: GroupKind::Cyclic, n, axis: PI / 2.0 })
    }

    /// D_n with the reflection axis at π/2 (mirrors image columns), as e2cnn's default.
    pub fn dihedral(n: usize) -> Result<Group> {
        Self::dihedral_with_axis(n, PI / 2.0)
    }

    /// D_n whose reflection mirrors the plane across the line at angle `axis` (radians).
    pub fn dihedral_with_axis(n: usize, axis: f64) -> Result<Group> {
        if n == 0 {
            return Err(EquiError::InvalidGroup("D_n needs n >= 1".into()));
        }
        if !axis.is_finite() {
            return Err(EquiError::InvalidGroup(format!("reflection axis must be finite, got {axis}")));
        }
        Ok(Group { kind: GroupKind::Dihedral, n, axis })
    }

    pub fn kind(&self) -> GroupKind {
        self.kind
    }
    /// Number of rotations n.
    pub fn rotations(&self) -> usize {
        self.n
    }
    pub fn axis(&self) -> f64 {
        self.axis
    }
    pub fn order(&self) -> usize {
        match self.kind {
            GroupKind::Cyclic => self.n,
            GroupKind::Dihedral => 2 * self.n,
        }
    }
    pub fn name(&self) -> String {
        match self.kind {
            GroupKind::Cyclic => format!("C{}", self.n),
            GroupKind::Dihedral => format!("D{}", self.n),
        }
    }

    /// All elements in canonical order (see the module documentation).
    pub fn elements(&self) -> Vec<Element> {
        (0..self.order()).map(|i| self.element(i)).collect()
    }
    pub fn element(&self, index: usize) -> Element {
        Element { flip: index >= self.n, rot: index % self.n }
    }
    pub fn index(&self, e: Element) -> usize {
        (e.flip as usize) * self.n + e.rot % self.n
    }
    pub fn identity(&self) -> Element {
        Element { flip: false, rot: 0 }
    }
    pub fn rotation(&self, k: i64) -> Element {
        Element { flip: false, rot: k.rem_euclid(self.n as i64) as usize }
    }
    /// The reflection s (only in D_n).
    pub fn reflection(&self) -> Option<Element> {
        (self.kind == GroupKind::Dihedral).then_some(Element { flip: true, rot: 0 })
    }

    /// a·b: (r^k1 s^f1)(r^k2 s^f2) = r^(k1 + (-1)^f1 k2) s^(f1 xor f2).
    pub fn compose(&self, a: Element, b: Element) -> Element {
        let n = self.n as i64;
        let k2 = if a.flip { -(b.rot as i64) } else { b.rot as i64 };
        Element { flip: a.flip ^ b.flip, rot: (a.rot as i64 + k2).rem_euclid(n) as usize }
    }
    pub fn inverse(&self, a: Element) -> Element {
        if a.flip {
            a
        } else {
            self.rotation(-(a.rot as i64))
        }
    }

    /// Rotation angle of the element's rotation part, 2πk/n.
    pub fn angle(&self, e: Element) -> f64 {
        2.0 * PI * e.rot as f64 / self.n as f64
    }

    /// The 2×2 matrix of the element acting on (x, y), row-major.
    pub fn plane_matrix(&self, e: Element) -> [[f64; 2]; 2] {
        let (c, s) = (self.angle(e).cos(), self.angle(e).sin());
        if !e.flip {
            [[c, -s], [s, c]]
        } else {
            let (c2, s2) = ((2.0 * self.axis).cos(), (2.0 * self.axis).sin());
            // R(α) · S(axis), with S = [[cos2β, sin2β], [sin2β, -cos2β]].
            [[c * c2 - s * s2, c * s2 + s * c2], [s * c2 + c * s2, s * s2 - c * c2]]
        }
    }

    /// For an element that maps the square pixel grid onto itself (rotations by multiples of
    /// 90°, reflections across an axis at a multiple of 45°), the grid operation: first
    /// transpose/flip as a reflection, then `quarter_turns` counter-clockwise quarter turns.
    /// `None` when the element needs interpolation.
    pub fn grid_action(&self, e: Element) -> Option<GridAction> {
        let q = (e.rot * 4) as f64 / self.n as f64;
        if (q - q.round()).abs() > 1e-9 {
            return None;
        }
        let quarter_turns = (q.round() as usize) % 4;
        let reflection = if e.flip {
            let a = self.axis.rem_euclid(PI) / (PI / 4.0);
            if (a - a.round()).abs() > 1e-9 {
                return None;
            }
            Some(match (a.round() as usize) % 4 {
                0 => GridReflection::FlipRows,       // across the x axis: y -> -y
                1 => GridReflection::AntiTranspose,  // across y = x
                2 => GridReflection::FlipCols,       // across the y axis: x -> -x
                _ => GridReflection::Transpose,      // across y = -x
            })
        } else {
            None
        };
        Some(GridAction { reflection, quarter_turns })
    }
}

impl fmt::Display for Group {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.name())
    }
}

/// How a reflection acts on an image indexed [row, col].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridReflection {
    FlipRows,
    FlipCols,
    /// swap row and col: the line y = -x in (x, y)
    Transpose,
    /// the line y = x
    AntiTranspose,
}

/// A symmetry of the pixel grid, applied to the last two dimensions of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridAction {
    pub reflection: Option<GridReflection>,
    pub quarter_turns: usize,
}

impl GridAction {
    /// Moves the content of `t` (…, H, W): output(x) = input(g⁻¹x). H must equal W when the
    /// action swaps the axes.
    pub fn apply(&self, t: &tch::Tensor) -> tch::Tensor {
        let d = t.dim() as i64;
        let (h, w) = (d - 2, d - 1);
        let mut out = match self.reflection {
            None => t.shallow_clone(),
            Some(GridReflection::FlipRows) => t.flip([h]),
            Some(GridReflection::FlipCols) => t.flip([w]),
            Some(GridReflection::Transpose) => t.transpose(h, w),
            Some(GridReflection::AntiTranspose) => t.transpose(h, w).flip([h, w]),
        };
        if self.quarter_turns > 0 {
            out = out.rot90(self.quarter_turns as i64, [h, w]);
        }
        out
    }
}
