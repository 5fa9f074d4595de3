//! The parameter-free equivariant modules. Pointwise maps (ReLU, max-pool) commute with the
//! group action only on permutation representations, so they refuse other field types when built.

use crate::error::{EquiError, Result};
use crate::field::{FieldType, GTensor};
use tch::Tensor;

fn pointwise_check(layer: &str, ft: &FieldType) -> Result<()> {
    if !ft.is_pointwise_safe() {
        return Err(EquiError::InvalidLayer {
            layer: layer.into(),
            msg: format!("pointwise operations are only equivariant on trivial, regular and quotient fields, got {ft}"),
        });
    }
    Ok(())
}

/// Which parameter-free operation a [`Pointwise`] layer applies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PointwiseOp {
    ReLU,
    /// max-pool with kernel = stride = k
    MaxPool(usize),
    /// bilinear upsampling by an integer factor, align_corners = false (channel-wise, so it is
    /// equivariant for every field type)
    Upsample(usize),
}

/// A parameter-free, field-type-preserving layer.
pub struct Pointwise {
    name: String,
    ftype: FieldType,
    op: PointwiseOp,
}

impl Pointwise {
    pub fn new(name: &str, ftype: &FieldType, op: PointwiseOp) -> Result<Pointwise> {
        // ReLU and max-pooling act per channel, which is equivariant only on permutation
        // fields; bilinear upsampling is linear and spatial, so it works on any field.
        if !matches!(op, PointwiseOp::Upsample(_)) {
            pointwise_check(name, ftype)?;
        }
        if matches!(op, PointwiseOp::MaxPool(0) | PointwiseOp::Upsample(0)) {
            return Err(EquiError::InvalidLayer { layer: name.into(), msg: "factor must be ≥ 1".into() });
        }
        Ok(Pointwise { name: name.into(), ftype: ftype.clone(), op })
    }
    pub fn relu(name: &str, ftype: &FieldType) -> Result<Pointwise> {
        Self::new(name, ftype, PointwiseOp::ReLU)
    }
    pub fn max_pool(name: &str, ftype: &FieldType, k: usize) -> Result<Pointwise> {
        Self::new(name, ftype, PointwiseOp::MaxPool(k))
    }
    pub fn upsample(name: &str, ftype: &FieldType, factor: usize) -> Result<Pointwise> {
        Self::new(name, ftype, PointwiseOp::Upsample(factor))
    }
    pub fn ftype(&self) -> &FieldType {
        &self.ftype
    }
    pub fn forward(&self, x: &GTensor) -> Result<GTensor> {
        x.expect_type(&self.ftype, &self.name)?;
        let shape_err = |e: tch::TchError| EquiError::Shape { layer: self.name.clone(), msg: e.to_string() };
        let t = &x.tensor;
        let out = match self.op {
            PointwiseOp::ReLU => t.f_relu().map_err(shape_err)?,
            PointwiseOp::MaxPool(k) => {
                let k = k as i64;
                t.f_max_pool2d([k, k], [k, k], [0, 0], [1, 1], false).map_err(shape_err)?
            }
            PointwiseOp::Upsample(f) => {
                let s = t.size();
                let f = f as i64;
                t.f_upsample_bilinear2d([s[2] * f, s[3] * f], false, None, None).map_err(shape_err)?
            }
        };
        Ok(GTensor::wrap(out, &self.ftype))
    }
}

/// Max over the channels of each permutation field: an invariant (trivial) field per field.
pub struct GroupPool {
    name: String,
    in_type: FieldType,
    out_type: FieldType,
}

impl GroupPool {
    pub fn new(name: &str, in_type: &FieldType) -> Result<GroupPool> {
        pointwise_check(name, in_type)?;
        let out_type = FieldType::trivial(in_type.group(), in_type.fields())?;
        Ok(GroupPool { name: name.into(), in_type: in_type.clone(), out_type })
    }
    pub fn out_type(&self) -> &FieldType {
        &self.out_type
    }
    pub fn forward(&self, x: &GTensor) -> Result<GTensor> {
        x.expect_type(&self.in_type, &self.name)?;
        let mut parts: Vec<Tensor> = Vec::with_capacity(self.in_type.fields());
        let mut off = 0i64;
        let dims: Vec<i64> = self.in_type.reprs().iter().map(|r| r.dim() as i64).collect();
        if dims.iter().all(|&d| d == dims[0]) {
            let s = x.tensor.size();
            let out = x.tensor.view([s[0], dims.len() as i64, dims[0], s[2], s[3]]).amax([2], false);
            return Ok(GTensor::wrap(out, &self.out_type));
        }
        for d in dims {
            parts.push(x.tensor.narrow(1, off, d).amax([1], true));
            off += d;
        }
        Ok(GTensor::wrap(Tensor::cat(&parts, 1), &self.out_type))
    }
}
