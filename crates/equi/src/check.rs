//! Numerical equivariance checks, shared by the test-suite and `symgrasp equi check`.

use crate::field::FieldType;
use crate::group::Element;
use crate::Result;
use tch::{Kind, Tensor};

/// max |a − b| / max |b| (0 when both vanish).
pub fn rel_error(a: &Tensor, b: &Tensor) -> f64 {
    let num = (a - b).abs().max().double_value(&[]);
    let den = b.abs().max().double_value(&[]);
    if den == 0.0 {
        num
    } else {
        num / den
    }
}

/// The largest relative error of f(g·x) against g·f(x) over the group elements that are exact on
/// the pixel grid. `f` maps tensors of type `in_type` to tensors of type `out_type`.
pub fn exact_equivariance_error(
    in_type: &FieldType,
    out_type: &FieldType,
    x: &Tensor,
    f: &dyn Fn(&Tensor) -> Result<Tensor>,
) -> Result<f64> {
    let y = f(x)?;
    let mut worst: f64 = 0.0;
    for g in in_type.group().elements() {
        let (Some(gx), Some(gy)) = (in_type.transform(x, g), out_type.transform(&y, g)) else { continue };
        worst = worst.max(rel_error(&f(&gx)?, &gy));
    }
    Ok(worst)
}

/// Rotates the content of (B, C, H, W) images counter-clockwise (as displayed) by `angle`
/// radians about the image centre, by bilinear interpolation, zeros outside.
pub fn rotate_image(x: &Tensor, angle: f64) -> Tensor {
    let (c, s) = (angle.cos(), angle.sin());
    let size = x.size();
    // output(u, v) = input(R⁻¹(u, v)) in normalised (u right, v down) coordinates
    let theta = Tensor::from_slice(&[c, -s, 0.0, s, c, 0.0])
        .view([1, 2, 3])
        .to_kind(x.kind())
        .expand([size[0], 2, 3], false)
        .contiguous();
    let grid = Tensor::affine_grid_generator(&theta, size.as_slice(), false);
    x.grid_sampler(&grid, 0, 0, false)
}

/// Equivariance error of `f` for a rotation that is not exact on the grid: input and output
/// are rotated by interpolation, the output fields permuted by ρ_out(g), and the error is
/// measured inside a central disk of radius `radius` pixels (away from the border).
pub fn interpolated_equivariance_error(
    out_type: &FieldType,
    g: Element,
    x: &Tensor,
    radius: f64,
    f: &dyn Fn(&Tensor) -> Result<Tensor>,
) -> Result<f64> {
    let angle = out_type.group().angle(g);
    let lhs = f(&rotate_image(x, angle))?;
    let rho = out_type.matrix(g).to_kind(lhs.kind());
    let y = rotate_image(&f(x)?, angle);
    let rhs = Tensor::einsum("oc,bchw->bohw", &[&rho, &y], None::<i64>);
    let (h, w) = (lhs.size()[2], lhs.size()[3]);
    let ys = Tensor::arange(h, (Kind::Float, lhs.device())).view([h, 1]) - (h - 1) as f64 / 2.0;
    let xs = Tensor::arange(w, (Kind::Float, lhs.device())).view([1, w]) - (w - 1) as f64 / 2.0;
    let mask = (&ys * &ys + &xs * &xs).le(radius * radius).to_kind(lhs.kind());
    let num = ((&lhs - &rhs) * &mask).abs().max().double_value(&[]);
    let den = (&rhs * &mask).abs().max().double_value(&[]).max(1e-12);
    Ok(num / den)
}

/// A smooth random test image: a sum of Gaussian blobs (B, C, n, n), seeded.
pub fn smooth_image(batch: i64, channels: i64, n: i64, blobs: usize, sigma: f64, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    let ys = Tensor::arange(n, (Kind::Float, tch::Device::Cpu)).view([1, 1, n, 1]);
    let xs = Tensor::arange(n, (Kind::Float, tch::Device::Cpu)).view([1, 1, 1, n]);
    let mut img = Tensor::zeros([batch, channels, n, n], (Kind::Float, tch::Device::Cpu));
    for _ in 0..blobs {
        let cy = Tensor::rand([batch, channels, 1, 1], (Kind::Float, tch::Device::Cpu)) * (n as f64 * 0.6) + n as f64 * 0.2;
        let cx = Tensor::rand([batch, channels, 1, 1], (Kind::Float, tch::Device::Cpu)) * (n as f64 * 0.6) + n as f64 * 0.2;
        let a = Tensor::randn([batch, channels, 1, 1], (Kind::Float, tch::Device::Cpu));
        let d2 = (&ys - cy).square() + (&xs - cx).square();
        img += a * (d2 / (-2.0 * sigma * sigma)).exp();
    }
    img
}

/// Per non-grid rotation of C_n (the angles that are not multiples of 90°): the interpolated
/// equivariance error of a 7×7 trivial → 2 regular C_n convolution and of an unconstrained
/// (plain, N(0, 0.1)-initialised) convolution of the same shape, on the same smooth images.
/// Returns (group element index, equivariant error, unconstrained error) per rotation.
pub fn non_grid_rotation_errors(n: usize) -> Result<Vec<(usize, f64, f64)>> {
    use crate::{ConvMode, ConvSpec, FieldType, GTensor, Group, R2Conv};
    let g = Group::cyclic(n)?;
    let ti = FieldType::trivial(&g, 1)?;
    let to = FieldType::regular(&g, 2)?;
    let spec = ConvSpec::same(7);
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let equi = R2Conv::new(&vs.root(), "equi", &ti, &to, spec)?;
    let pvs = tch::nn::VarStore::new(tch::Device::Cpu);
    let plain = R2Conv::build(&pvs.root(), "plain", &ti, &to, spec, ConvMode::Plain)?;
    tch::no_grad(|| {
        for (_, mut v) in pvs.variables() {
            let _ = v.normal_(0.0, 0.1);
        }
    });
    let x = smooth_image(2, 1, 41, 12, 3.0, 7);
    let mut out = Vec::new();
    for k in 1..n {
        let e = g.element(k);
        if g.grid_action(e).is_some() {
            continue;
        }
        let run = |c: &R2Conv| interpolated_equivariance_error(&to, e, &x, 12.0, &|t| Ok(c.forward(&GTensor::new(t.shallow_clone(), &ti)?)?.tensor));
        out.push((k, run(&equi)?, run(&plain)?));
    }
    Ok(out)
}
