//! `symgrasp equi check`: exact equivariance of every layer type and of both reference
//! networks, e2cnn's basis sizes, and the paper networks' parameter counts.

use anyhow::Result;
use equi::basis::kernel_basis;
use equi::check::{exact_equivariance_error, non_grid_rotation_errors};
use equi::{ConvMode, ConvSpec, FieldType, GTensor, Group, GroupPool, Pointwise, R2Conv, Representation};
use learner::{EquiNet, Q1Config, Q1Net, Q2Config, Q2Net};
use serde_json::{json, Map, Value};
use tch::{nn, Device, Kind, Tensor};

fn field_types(g: &Group) -> Result<Vec<FieldType>> {
    let triv = Representation::trivial(g);
    let reg = Representation::regular(g);
    let q = match g.kind() {
        equi::GroupKind::Cyclic => Representation::quotient_rotations(g, 2)?,
        equi::GroupKind::Dihedral => Representation::quotient_dihedral(g, 2)?,
    };
    Ok(vec![
        FieldType::repeat(g, &triv, 2)?,
        FieldType::repeat(g, &reg, 2)?,
        FieldType::repeat(g, &q, 2)?,
        FieldType::new(g, vec![triv, reg, q])?,
    ])
}

/// Worst exact (grid-rotation) equivariance errors, relative to the output's size.
struct ExactErrors {
    /// over conv layers (all field-type pairs) and pointwise layers
    layers: f64,
    paper_q1: f64,
    paper_q2: f64,
}

impl ExactErrors {
    /// The worse of the paper's two whole networks.
    fn networks(&self) -> f64 {
        self.paper_q1.max(self.paper_q2)
    }
}

fn exact_errors() -> Result<ExactErrors> {
    tch::manual_seed(0);
    let mut worst_layers: f64 = 0.0;
    for g in [Group::cyclic(4)?, Group::dihedral(4)?, Group::cyclic(16)?] {
        let types = field_types(&g)?;
        for ti in &types {
            for to in &types {
                let vs = nn::VarStore::new(Device::Cpu);
                let conv = R2Conv::new(&vs.root(), "conv", ti, to, ConvSpec::same(3))?;
                let x = Tensor::randn([2, ti.channels() as i64, 11, 11], (Kind::Float, Device::Cpu));
                let e = tch::no_grad(|| exact_equivariance_error(ti, to, &x, &|t| Ok(conv.forward(&GTensor::new(t.shallow_clone(), ti)?)?.tensor)))?;
                worst_layers = worst_layers.max(e);
            }
            let x = Tensor::randn([2, ti.channels() as i64, 16, 16], (Kind::Float, Device::Cpu));
            for op in [equi::PointwiseOp::ReLU, equi::PointwiseOp::MaxPool(2), equi::PointwiseOp::Upsample(2)] {
                let l = Pointwise::new("pw", ti, op)?;
                let e = exact_equivariance_error(ti, ti, &x, &|t| Ok(l.forward(&GTensor::new(t.shallow_clone(), ti)?)?.tensor))?;
                worst_layers = worst_layers.max(e);
            }
            let gp = GroupPool::new("gp", ti)?;
            let e = exact_equivariance_error(ti, gp.out_type(), &x, &|t| Ok(gp.forward(&GTensor::new(t.shallow_clone(), ti)?)?.tensor))?;
            worst_layers = worst_layers.max(e);
        }
    }
    let q1 = Q1Net::new(&Q1Config::paper(), Device::Cpu, ConvMode::Equivariant)?;
    let d4 = Group::dihedral(4)?;
    let t = FieldType::trivial(&d4, 1)?;
    let x = Tensor::rand([1, 1, 32, 32], (Kind::Float, Device::Cpu)) * 0.1;
    let e1 = tch::no_grad(|| exact_equivariance_error(&t, &t, &x, &|x| Ok(q1.forward(x)?)))?;
    let q2 = Q2Net::new(&Q2Config::paper(), Device::Cpu, ConvMode::Equivariant)?;
    let x = Tensor::rand([2, 1, 32, 32], (Kind::Float, Device::Cpu)) * 0.1;
    let e2 = tch::no_grad(|| -> Result<f64> {
        let y = q2.forward(&x)?;
        let mut w: f64 = 0.0;
        for q in 1..4 {
            w = w.max(equi::check::rel_error(&q2.forward(&x.rot90(q, [2, 3]))?, &y.roll([4 * q], [2])));
        }
        Ok(w)
    })?;
    Ok(ExactErrors { layers: worst_layers, paper_q1: e1, paper_q2: e2 })
}

fn basis_sizes() -> Result<Map<String, Value>> {
    let d4 = Group::dihedral(4)?;
    let c16 = Group::cyclic(16)?;
    let (dt, dr) = (Representation::trivial(&d4), Representation::regular(&d4));
    let (ct, cr, cq) = (Representation::trivial(&c16), Representation::regular(&c16), Representation::quotient_rotations(&c16, 2)?);
    let cases = [
        ("D4_k3_trivial_regular", &dt, &dr, 3),
        ("D4_k3_regular_regular", &dr, &dr, 3),
        ("D4_k3_regular_trivial", &dr, &dt, 3),
        ("D4_k1_trivial_trivial", &dt, &dt, 1),
        ("C16_k7_trivial_regular", &ct, &cr, 7),
        ("C16_k5_regular_regular", &cr, &cr, 5),
        ("C16_k3_regular_regular", &cr, &cr, 3),
        ("C16_k4_regular_quotient", &cr, &cq, 4),
    ];
    let mut m = Map::new();
    for (name, i, o, k) in cases {
        m.insert(name.into(), json!(kernel_basis(i, o, k)?.size));
    }
    Ok(m)
}

/// Worst interpolated (non-grid) rotation error of a C_n conv and of an unconstrained one.
fn interpolated(n: usize) -> Result<(f64, f64)> {
    let errs = non_grid_rotation_errors(n)?;
    Ok(errs.iter().fold((0.0f64, 0.0f64), |(we, wp), &(_, e, p)| (we.max(e), wp.max(p))))
}

pub fn run(as_json: bool) -> Result<()> {
    let exact = exact_errors()?;
    let sizes = basis_sizes()?;
    let q1 = Q1Net::new(&Q1Config::paper(), Device::Cpu, ConvMode::Equivariant)?.num_params();
    let q2 = Q2Net::new(&Q2Config::paper(), Device::Cpu, ConvMode::Equivariant)?.num_params();
    let (c16e, c16p) = interpolated(16)?;
    let (c8e, c8p) = interpolated(8)?;
    let out = json!({
        "max_rel_error_exact": exact.layers.max(exact.networks()),
        "exact_errors": {"layers": exact.layers, "paper_q1": exact.paper_q1, "paper_q2": exact.paper_q2},
        "basis_sizes": sizes,
        "paper_q1_params": q1,
        "paper_q2_params": q2,
        "interpolated_rotation_error": {
            "C16": {"equivariant": c16e, "unconstrained": c16p},
            "C8": {"equivariant": c8e, "unconstrained": c8p},
        },
    });
    if as_json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    // One layer is held to 1e-5. The paper's whole networks are held to 1e-4: f32 rounding
    // through their depth alone reads 6e-6 to 1.2e-5, by CPU and thread count (1.09e-5 for q1
    // on an AVX2-only EPYC), while a broken symmetry is O(0.1) (`tests/networks.rs` uses the
    // same bound).
    let layers = exact.layers;
    anyhow::ensure!(layers <= 1e-5, "a layer's exact equivariance error {layers:e} exceeds 1e-5");
    let nets = exact.networks();
    anyhow::ensure!(nets <= 1e-4, "the paper networks' exact equivariance error {nets:e} exceeds 1e-4");
    Ok(())
}
