//! Steerable kernel bases for R2 convolutions between two representations.
//!
//! The kernels solve K(g·y) = ρ_out(g) K(y) ρ_in(g)⁻¹ for every g in the group. Like e2cnn, a
//! kernel is a sum over rings of a Gaussian radial profile times band-limited circular
//! harmonics; unlike e2cnn we do not derive the harmonics irrep by irrep. For each ring we write
//! the angular part as matrix-valued coefficients on {1, cos mφ, sin mφ : m ≤ F} and project that
//! space onto its equivariant subspace with the Reynolds operator P = mean_g T_g, where
//! (T_g K)(y) = ρ_out(g) K(g⁻¹y) ρ_in(g)⁻¹. Rotations and reflections keep each harmonic
//! frequency, so this subspace is exactly the span of e2cnn's analytic basis with the same
//! frequency cut-off (the tests check the span against e2cnn's sampled basis).
//!
//! The solution is then sampled on the k×k grid at cell centres (x = col − c, y = c − row).
//! At the origin the angle is undefined; there only the frequency-0 coefficient survives, which
//! keeps the sampled kernel exactly equivariant under the grid symmetries. Elements that vanish
//! on the grid (a radius-0 ring on an even grid) are dropped, and the survivors are
//! orthonormalised, so the returned basis has unit-norm, mutually orthogonal elements.
//!
//! Bases are cached by (group, representations, kernel size, ring settings) and shared by every
//! layer that asks for the same one.

use crate::error::{EquiError, Result};
use crate::group::Group;
use crate::repr::Representation;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};
use tch::{Device, Kind, Tensor};

/// Radial rings and frequency cut-off of a basis: e2cnn's defaults unless set otherwise.
#[derive(Clone, Debug, PartialEq)]
pub struct RingSettings {
    /// (radius, sigma, max frequency) per ring.
    pub rings: Vec<(f64, f64, usize)>,
}

impl RingSettings {
    /// e2cnn 0.1.7's defaults for kernel size k: rings at linspace(0, (k−1)/2, ceil(k/2));
    /// sigma 0.6, 0.4 for the last ring, 0.005 for a ring at radius 0; frequency cut-off
    /// `_manual_fco1` with max radius k/2.
    pub fn e2cnn_default(k: usize) -> RingSettings {
        let n = k.div_ceil(2);
        let last = ((k - 1) / 2) as f64;
        let max_radius = (k / 2) as f64;
        let rings = (0..n)
            .map(|i| {
                let r = if n == 1 { 0.0 } else { last * i as f64 / (n - 1) as f64 };
                let sigma = if r == 0.0 {
                    0.005
                } else if i == n - 1 {
                    0.4
                } else {
                    0.6
                };
                let f = if r == 0.0 {
                    0.0
                } else if (r - max_radius).abs() < 1e-9 {
                    (2.0 * r).min(2.0)
                } else {
                    (2.0 * r).min(2.0 * r - ((r + 1.0) % 2.0))
                };
                (r, sigma, f.max(0.0).floor() as usize)
            })
            .collect();
        RingSettings { rings }
    }
    fn key(&self) -> String {
        self.rings.iter().map(|(r, s, f)| format!("{r}:{s}:{f}")).collect::<Vec<_>>().join(",")
    }
}

/// A sampled basis: `size` filters of shape (d_out, d_in, k, k), orthonormal as vectors.
#[derive(Debug)]
pub struct KernelBasis {
    pub key: String,
    pub size: usize,
    pub d_out: usize,
    pub d_in: usize,
    pub k: usize,
    /// row-major [size, d_out, d_in, k, k], f32
    data: Vec<f32>,
}

impl KernelBasis {
    /// The basis as a (size, d_out, d_in, k, k) tensor.
    pub fn tensor(&self, kind: Kind, device: Device) -> Tensor {
        Tensor::from_slice(&self.data)
            .view([self.size as i64, self.d_out as i64, self.d_in as i64, self.k as i64, self.k as i64])
            .to_kind(kind)
            .to_device(device)
    }
    pub fn data(&self) -> &[f32] {
        &self.data
    }
}

fn cache() -> &'static Mutex<HashMap<String, Arc<KernelBasis>>> {
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<KernelBasis>>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// The basis for kernels of size k from `r_in` to `r_out` with e2cnn's default rings; cached.
pub fn kernel_basis(r_in: &Representation, r_out: &Representation, k: usize) -> Result<Arc<KernelBasis>> {
    kernel_basis_with(r_in, r_out, k, &RingSettings::e2cnn_default(k))
}

pub fn kernel_basis_with(
    r_in: &Representation,
    r_out: &Representation,
    k: usize,
    rings: &RingSettings,
) -> Result<Arc<KernelBasis>> {
    let group = r_in.group();
    let key = format!(
        "{}(axis {:.6})|{}->{}|k{}|{}",
        group,
        group.axis(),
        r_in.name(),
        r_out.name(),
        k,
        rings.key()
    );
    if let Some(b) = cache().lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
        return Ok(b.clone());
    }
    if r_out.group() != group {
        return Err(EquiError::Basis { key, msg: format!("representations of different groups ({} and {})", group, r_out.group()) });
    }
    if k == 0 {
        return Err(EquiError::Basis { key, msg: "kernel size must be at least 1".into() });
    }
    let basis = Arc::new(build_single_threaded(r_in, r_out, k, rings, key.clone())?);
    cache().lock().unwrap_or_else(|e| e.into_inner()).insert(key, basis.clone());
    Ok(basis)
}

/// Matrix A(g) (J×J) with h_j(g⁻¹·φ) = Σ_l A_jl h_l(φ), on h = (1, cos φ, sin φ, cos 2φ, ...).
fn harmonic_action(group: &Group, g: crate::group::Element, fmax: usize) -> Vec<f64> {
    let jn = 2 * fmax + 1;
    let mut a = vec![0.0; jn * jn];
    a[0] = 1.0;
    // g = r^k s^f maps angle φ to (f ? 2β − φ : φ) + α, so g⁻¹(φ) = σφ + c.
    let alpha = group.angle(g);
    let (sigma, c) = if g.flip { (-1.0, 2.0 * group.axis() + alpha) } else { (1.0, -alpha) };
    for m in 1..=fmax {
        let (cj, sj) = (2 * m - 1, 2 * m);
        let (cm, sm) = ((m as f64 * c).cos(), (m as f64 * c).sin());
        // cos(m(σφ+c)) = cos(mc) cos(mφ) − σ sin(mc) sin(mφ)
        a[cj * jn + cj] = cm;
        a[cj * jn + sj] = -sigma * sm;
        // sin(m(σφ+c)) = sin(mc) cos(mφ) + σ cos(mc) sin(mφ)
        a[sj * jn + cj] = sm;
        a[sj * jn + sj] = sigma * cm;
    }
    a
}

fn mat(v: &[f64], r: usize, c: usize) -> Tensor {
    Tensor::from_slice(v).view([r as i64, c as i64])
}

/// Orthonormal basis (rows, shape [n, J, d_out, d_in]) of equivariant angular coefficients
/// with frequencies ≤ fmax.
fn equivariant_coefficients(r_in: &Representation, r_out: &Representation, fmax: usize) -> Tensor {
    let group = r_in.group();
    let (di, d_o, jn) = (r_in.dim(), r_out.dim(), 2 * fmax + 1);
    let dim = (jn * d_o * di) as i64;
    let mut p = Tensor::zeros([dim, dim], (Kind::Double, Device::Cpu));
    let els = group.elements();
    for &g in &els {
        let a = mat(&harmonic_action(group, g, fmax), jn, jn).transpose(0, 1).contiguous();
        let ro = mat(r_out.matrix(g), d_o, d_o);
        let ri = mat(r_in.matrix(g), di, di);
        p += a.kron(&ro).kron(&ri);
    }
    p /= els.len() as f64;
    // P is a symmetric projector; its eigenvectors with eigenvalue 1 span the equivariant space.
    let p = (&p + p.transpose(0, 1)) * 0.5;
    let (evals, evecs) = p.linalg_eigh("L");
    let keep = evals.gt(0.5).nonzero().squeeze_dim(1);
    evecs.index_select(1, &keep).transpose(0, 1).contiguous().view([-1, jn as i64, d_o as i64, di as i64])
}

/// `build` with libtorch on one thread. The eigen- and singular-vector solvers return different
/// (equally valid) bases of a degenerate space depending on the thread count; one thread makes
/// the basis, and so the meaning of saved coefficients and of a seeded initialisation, the same
/// whatever thread count a run uses.
fn build_single_threaded(r_in: &Representation, r_out: &Representation, k: usize, rings: &RingSettings, key: String) -> Result<KernelBasis> {
    let threads = tch::get_num_threads();
    tch::set_num_threads(1);
    let built = build(r_in, r_out, k, rings, key);
    tch::set_num_threads(threads);
    built
}

fn build(r_in: &Representation, r_out: &Representation, k: usize, rings: &RingSettings, key: String) -> Result<KernelBasis> {
    let (di, d_o) = (r_in.dim(), r_out.dim());
    let c = (k as f64 - 1.0) / 2.0;
    let pts: Vec<(f64, f64)> = (0..k * k)
        .map(|idx| {
            let (row, col) = ((idx / k) as f64, (idx % k) as f64);
            (col - c, c - row)
        })
        .collect();
    let mut coeff_cache: HashMap<usize, Tensor> = HashMap::new();
    let mut sampled: Vec<Tensor> = Vec::new();
    for &(radius, sigma, fmax) in &rings.rings {
        let coeffs = coeff_cache
            .entry(fmax)
            .or_insert_with(|| equivariant_coefficients(r_in, r_out, fmax))
            .shallow_clone();
        if coeffs.size()[0] == 0 {
            continue;
        }
        let jn = 2 * fmax + 1;
        // harmonics × radial profile at each grid point: [J, k²]
        let mut hw = vec![0.0f64; jn * k * k];
        for (p, &(x, y)) in pts.iter().enumerate() {
            let r = (x * x + y * y).sqrt();
            let w = (-(r - radius).powi(2) / (2.0 * sigma * sigma)).exp();
            if r < 1e-9 {
                hw[p] = w; // only the constant harmonic is defined at the origin
                continue;
            }
            let phi = y.atan2(x);
            hw[p] = w;
            for m in 1..=fmax {
                hw[(2 * m - 1) * k * k + p] = w * (m as f64 * phi).cos();
                hw[(2 * m) * k * k + p] = w * (m as f64 * phi).sin();
            }
        }
        let hw = mat(&hw, jn, k * k);
        sampled.push(Tensor::einsum("bjoi,jp->boip", &[&coeffs, &hw], None::<i64>).flatten(1, -1));
    }
    let empty = || KernelBasis { key: key.clone(), size: 0, d_out: d_o, d_in: di, k, data: vec![] };
    if sampled.is_empty() {
        return Ok(empty());
    }
    let m = Tensor::cat(&sampled, 0);
    // Orthonormalise the sampled span; directions that vanish on the grid are dropped.
    let (_u, s, v) = m.svd(true, true);
    let vh = v.transpose(0, 1);
    let smax = s.max().double_value(&[]);
    if smax < 1e-9 {
        return Ok(empty());
    }
    let keep = s.gt(smax * 1e-6).nonzero().squeeze_dim(1);
    let basis = vh.index_select(0, &keep);
    let size = basis.size()[0] as usize;
    // Fix each element's sign so the basis is reproducible: largest-magnitude entry positive.
    let idx = basis.abs().argmax(1, true);
    let sign = basis.gather(1, &idx, false).sign();
    let basis = (basis * sign).to_kind(Kind::Float).contiguous();
    let data = Vec::<f32>::try_from(basis.flatten(0, -1)).map_err(|e| EquiError::Basis { key: key.clone(), msg: e.to_string() })?;
    Ok(KernelBasis { key, size, d_out: d_o, d_in: di, k, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The basis must not depend on the caller's thread count: a checkpoint stores coefficients
    /// in basis coordinates, and a seeded initialisation draws them.
    #[test]
    fn basis_is_the_same_whatever_the_thread_count() {
        let g = Group::cyclic(16).unwrap();
        let reg = Representation::regular(&g);
        let rings = RingSettings::e2cnn_default(5);
        let before = tch::get_num_threads();
        let mut built = Vec::new();
        for threads in [2, 1] {
            tch::set_num_threads(threads);
            built.push(build_single_threaded(&reg, &reg, 5, &rings, "test".into()).unwrap());
        }
        tch::set_num_threads(before);
        assert_eq!(tch::get_num_threads(), before, "the caller's thread count is restored");
        assert_eq!(built[0].size, built[1].size);
        let max_diff = built[0].data.iter().zip(&built[1].data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(max_diff < 1e-5, "bases built under 2 and 1 threads differ by {max_diff}");
    }
}
