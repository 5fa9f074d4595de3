//! Field types (a group plus a list of representations, one per field) and the typed tensor
//! that carries one, so that a layer wired to the wrong field type fails when it is called
//! (and networks check their wiring when they are built).

use crate::error::{EquiError, Result};
use crate::group::{Element, Group};
use crate::repr::{Repr, Representation};
use std::fmt;
use std::sync::Arc;
use tch::{Kind, Tensor};

#[derive(Clone, Debug)]
pub struct FieldType {
    group: Group,
    reprs: Vec<Repr>,
}

impl FieldType {
    pub fn new(group: &Group, reprs: Vec<Repr>) -> Result<FieldType> {
        if reprs.is_empty() {
            return Err(EquiError::InvalidFieldType("a field type needs at least one field".into()));
        }
        if let Some(r) = reprs.iter().find(|r| r.group() != group) {
            return Err(EquiError::InvalidFieldType(format!(
                "representation {} is of group {}, not {group}",
                r.name(),
                r.group()
            )));
        }
        Ok(FieldType { group: group.clone(), reprs })
    }
    /// `n` copies of one representation.
    pub fn repeat(group: &Group, repr: &Repr, n: usize) -> Result<FieldType> {
        Self::new(group, vec![repr.clone(); n])
    }
    pub fn trivial(group: &Group, n: usize) -> Result<FieldType> {
        Self::repeat(group, &Representation::trivial(group), n)
    }
    pub fn regular(group: &Group, n: usize) -> Result<FieldType> {
        Self::repeat(group, &Representation::regular(group), n)
    }

    pub fn group(&self) -> &Group {
        &self.group
    }
    pub fn reprs(&self) -> &[Repr] {
        &self.reprs
    }
    pub fn fields(&self) -> usize {
        self.reprs.len()
    }
    /// Number of tensor channels: the sum of the field dimensions.
    pub fn channels(&self) -> usize {
        self.reprs.iter().map(|r| r.dim()).sum()
    }
    /// Whether every field is a permutation representation (so pointwise maps are equivariant).
    pub fn is_pointwise_safe(&self) -> bool {
        self.reprs.iter().all(|r| r.is_permutation())
    }
    /// The field type with `other`'s fields appended.
    pub fn concat(&self, other: &FieldType) -> Result<FieldType> {
        if self.group != other.group {
            return Err(EquiError::InvalidFieldType(format!(
                "cannot concatenate fields of {} and {}",
                self.group, other.group
            )));
        }
        let mut reprs = self.reprs.clone();
        reprs.extend(other.reprs.iter().cloned());
        Self::new(&self.group, reprs)
    }

    /// Block-diagonal ρ(g) over all channels, as a (C, C) f64 tensor.
    pub fn matrix(&self, g: Element) -> Tensor {
        let c = self.channels();
        let mut m = vec![0.0f64; c * c];
        let mut off = 0;
        for r in &self.reprs {
            let d = r.dim();
            let rm = r.matrix(g);
            for i in 0..d {
                for j in 0..d {
                    m[(off + i) * c + off + j] = rm[i * d + j];
                }
            }
            off += d;
        }
        Tensor::from_slice(&m).view([c as i64, c as i64])
    }

    /// The action of g on a feature map of this type: out(x) = ρ(g) in(g⁻¹x). Exact for the
    /// elements that map the pixel grid onto itself; `None` for the others.
    pub fn transform(&self, t: &Tensor, g: Element) -> Option<Tensor> {
        let grid = self.group.grid_action(g)?;
        let moved = grid.apply(t);
        let m = self.matrix(g).to_kind(t.kind()).to_device(t.device());
        Some(Tensor::einsum("oc,bchw->bohw", &[&m, &moved], None::<i64>))
    }
}

impl PartialEq for FieldType {
    fn eq(&self, other: &Self) -> bool {
        self.group == other.group
            && self.reprs.len() == other.reprs.len()
            && self.reprs.iter().zip(&other.reprs).all(|(a, b)| Arc::ptr_eq(a, b) || **a == **b)
    }
}

impl fmt::Display for FieldType {
    /// Compact description, e.g. `D4[16×regular]` or `C16[4×quotient(C16/C2)]`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}[", self.group)?;
        let mut i = 0;
        let mut first = true;
        while i < self.reprs.len() {
            let mut j = i;
            while j < self.reprs.len() && *self.reprs[j] == *self.reprs[i] {
                j += 1;
            }
            if !first {
                write!(f, ", ")?;
            }
            write!(f, "{}×{}", j - i, self.reprs[i].name())?;
            first = false;
            i = j;
        }
        write!(f, "]")
    }
}

/// A (B, C, H, W) tensor together with the field type of its channels.
#[derive(Debug)]
pub struct GTensor {
    pub tensor: Tensor,
    pub ftype: FieldType,
}

impl GTensor {
    /// Wraps `tensor`, checking that it is 4-d with the field type's channel count.
    pub fn new(tensor: Tensor, ftype: &FieldType) -> Result<GTensor> {
        let size = tensor.size();
        if size.len() != 4 {
            return Err(EquiError::Shape {
                layer: "GTensor".into(),
                msg: format!("expected a (B, C, H, W) tensor, got shape {size:?}"),
            });
        }
        if size[1] as usize != ftype.channels() {
            return Err(EquiError::Shape {
                layer: "GTensor".into(),
                msg: format!("field type {ftype} has {} channels, tensor has {}", ftype.channels(), size[1]),
            });
        }
        if !matches!(tensor.kind(), Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16) {
            return Err(EquiError::Shape {
                layer: "GTensor".into(),
                msg: format!("expected a floating-point tensor, got {:?}", tensor.kind()),
            });
        }
        Ok(GTensor { tensor, ftype: ftype.clone() })
    }
    /// Builds without checks; for layers whose output shape is correct by construction.
    pub(crate) fn wrap(tensor: Tensor, ftype: &FieldType) -> GTensor {
        GTensor { tensor, ftype: ftype.clone() }
    }
    pub fn shallow_clone(&self) -> GTensor {
        GTensor { tensor: self.tensor.shallow_clone(), ftype: self.ftype.clone() }
    }
    /// Checks that this tensor has field type `expected`; `layer` names the caller in the error.
    pub fn expect_type(&self, expected: &FieldType, layer: &str) -> Result<()> {
        if &self.ftype != expected {
            return Err(EquiError::FieldTypeMismatch {
                layer: layer.into(),
                expected: expected.to_string(),
                got: self.ftype.to_string(),
            });
        }
        Ok(())
    }
    /// g acting on this feature map (exact grid elements only).
    pub fn transform(&self, g: Element) -> Option<GTensor> {
        Some(GTensor::wrap(self.ftype.transform(&self.tensor, g)?, &self.ftype))
    }
    /// Channel-wise concatenation; the field types are concatenated in the same order.
    pub fn cat(parts: &[&GTensor]) -> Result<GTensor> {
        let first = parts.first().ok_or_else(|| EquiError::InvalidFieldType("nothing to concatenate".into()))?;
        let mut ft = first.ftype.clone();
        for p in &parts[1..] {
            ft = ft.concat(&p.ftype)?;
        }
        let ts: Vec<&Tensor> = parts.iter().map(|p| &p.tensor).collect();
        Ok(GTensor::wrap(Tensor::cat(&ts, 1), &ft))
    }
}
