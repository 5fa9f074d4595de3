//! Exact equivariance of every layer type under the grid-exact elements of C4, D4 and C16
//! (its C4 subgroup), and interpolated equivariance of C16 / C8 at non-grid angles.

mod common;
use common::*;
use equi::check::{exact_equivariance_error, non_grid_rotation_errors, rotate_image, smooth_image};
use equi::{ConvSpec, FieldType, GTensor, Group, GroupPool, Pointwise, R2Conv, Representation};
use tch::{nn, Device, Kind, Tensor};

fn field_types(g: &Group) -> Vec<(&'static str, FieldType)> {
    let triv = Representation::trivial(g);
    let reg = Representation::regular(g);
    let mut v = vec![
        ("trivial", FieldType::repeat(g, &triv, 2).unwrap()),
        ("regular", FieldType::repeat(g, &reg, 2).unwrap()),
        ("mixed", FieldType::new(g, vec![triv.clone(), reg.clone(), triv.clone()]).unwrap()),
    ];
    if g.rotations() % 2 == 0 {
        let q = match g.kind() {
            equi::GroupKind::Cyclic => Representation::quotient_rotations(g, 2).unwrap(),
            equi::GroupKind::Dihedral => Representation::quotient_dihedral(g, 2).unwrap(),
        };
        v.push(("quotient", FieldType::repeat(g, &q, 2).unwrap()));
    }
    let irr = match g.kind() {
        equi::GroupKind::Cyclic => Representation::irrep(g, 0, 1).unwrap(),
        equi::GroupKind::Dihedral => Representation::irrep(g, 1, 1).unwrap(),
    };
    v.push(("irrep", FieldType::new(g, vec![irr, triv]).unwrap()));
    v
}

fn groups() -> Vec<Group> {
    vec![Group::cyclic(4).unwrap(), Group::dihedral(4).unwrap(), Group::cyclic(16).unwrap()]
}

#[test]
fn r2conv_is_exactly_equivariant_for_every_field_type_pair() {
    let mut worst: f64 = 0.0;
    for g in groups() {
        let types = field_types(&g);
        for (ni, ti) in &types {
            for (no, to) in &types {
                for spec in [ConvSpec::same(3), ConvSpec::same(5).stride(2), ConvSpec::same(3).dilation(2).padding(2), ConvSpec::same(4).padding(0)] {
                    let vs = nn::VarStore::new(Device::Cpu);
                    let conv = match R2Conv::new(&vs.root(), "conv", ti, to, spec) {
                        Ok(c) => c,
                        Err(e) => panic!("{g} {ni}->{no} {spec:?}: {e}"),
                    };
                    tch::no_grad(|| {
                        let _ = vs.variables().get("bias").map(|b| b.shallow_clone().uniform_(-1.0, 1.0));
                    });
                    let n = if spec.kernel % 2 == 0 { 12 } else { 11 };
                    let x = Tensor::randn([2, ti.channels() as i64, n, n], (Kind::Float, Device::Cpu));
                    let err = exact_equivariance_error(ti, to, &x, &|t| Ok(conv.forward(&GTensor::new(t.shallow_clone(), ti)?)?.tensor)).unwrap();
                    assert!(err <= 1e-5, "{g} {ni}->{no} {spec:?}: relative error {err:e}");
                    worst = worst.max(err);
                }
            }
        }
    }
    eprintln!("worst exact equivariance error over conv layers: {worst:e}");
}

#[test]
fn pointwise_layers_are_exactly_equivariant() {
    for g in groups() {
        for (name, ft) in field_types(&g) {
            let x = Tensor::randn([2, ft.channels() as i64, 16, 16], (Kind::Float, Device::Cpu));
            let mut layers: Vec<(String, Box<dyn Fn(&Tensor) -> equi::Result<Tensor>>, FieldType)> = Vec::new();
            let up = Pointwise::upsample("up", &ft, 2).unwrap();
            let ft2 = ft.clone();
            layers.push(("upsample".into(), Box::new(move |t| Ok(up.forward(&GTensor::new(t.shallow_clone(), &ft2)?)?.tensor)), ft.clone()));
            if ft.is_pointwise_safe() {
                let relu = Pointwise::relu("relu", &ft).unwrap();
                let pool = Pointwise::max_pool("pool", &ft, 2).unwrap();
                let gp = GroupPool::new("gpool", &ft).unwrap();
                let (a, b, c) = (ft.clone(), ft.clone(), ft.clone());
                layers.push(("relu".into(), Box::new(move |t| Ok(relu.forward(&GTensor::new(t.shallow_clone(), &a)?)?.tensor)), ft.clone()));
                layers.push(("maxpool".into(), Box::new(move |t| Ok(pool.forward(&GTensor::new(t.shallow_clone(), &b)?)?.tensor)), ft.clone()));
                let gout = gp.out_type().clone();
                layers.push(("grouppool".into(), Box::new(move |t| Ok(gp.forward(&GTensor::new(t.shallow_clone(), &c)?)?.tensor)), gout));
            } else {
                assert!(Pointwise::relu("relu", &ft).is_err(), "ReLU on {name} must be refused");
                assert!(GroupPool::new("gp", &ft).is_err());
            }
            for (lname, f, out) in &layers {
                let err = exact_equivariance_error(&ft, out, &x, f.as_ref()).unwrap();
                assert!(err <= 1e-5, "{g} {name} {lname}: {err:e}");
            }
            // concatenation of two typed tensors transforms field by field
            let a = GTensor::new(x.shallow_clone(), &ft).unwrap();
            let cat = GTensor::cat(&[&a, &a]).unwrap();
            for e in g.elements() {
                if let Some(gc) = cat.transform(e) {
                    let ga = a.transform(e).unwrap();
                    let want = Tensor::cat(&[&ga.tensor, &ga.tensor], 1);
                    assert!(rel_err(&gc.tensor, &want) < 1e-6);
                }
            }
        }
    }
}

#[test]
fn grid_rotation_matches_counter_clockwise_convention() {
    // A pixel at the top right (x = 1, y = 1) goes to the top left under +90°.
    let t = Tensor::zeros([1, 1, 3, 3], (Kind::Float, Device::Cpu));
    let _ = t.get(0).get(0).get(0).get(2).fill_(1.0);
    let g = Group::cyclic(4).unwrap();
    let r = g.grid_action(g.rotation(1)).unwrap().apply(&t);
    assert_eq!(r.double_value(&[0, 0, 0, 0]), 1.0);
    // the interpolating rotation agrees with the grid rotation at 90°
    let x = smooth_image(1, 1, 21, 4, 3.0, 3);
    let interp = rotate_image(&x, std::f64::consts::FRAC_PI_2);
    let exact = g.grid_action(g.rotation(1)).unwrap().apply(&x);
    assert!(rel_err(&interp, &exact) < 1e-4);
    // s mirrors columns: (x, y) -> (-x, y)
    let d = Group::dihedral(4).unwrap();
    let m = d.plane_matrix(d.reflection().unwrap());
    assert!((m[0][0] + 1.0).abs() < 1e-12 && (m[1][1] - 1.0).abs() < 1e-12);
    let f = d.grid_action(d.reflection().unwrap()).unwrap().apply(&t);
    assert_eq!(f.double_value(&[0, 0, 0, 0]), 1.0);
}

#[test]
fn group_laws_hold() {
    for g in [Group::cyclic(5).unwrap(), Group::dihedral(6).unwrap(), Group::dihedral_with_axis(3, 0.3).unwrap()] {
        let els = g.elements();
        for &a in &els {
            assert_eq!(g.compose(a, g.inverse(a)), g.identity());
            for &b in &els {
                // the plane action is a homomorphism
                let (ma, mb, mab) = (g.plane_matrix(a), g.plane_matrix(b), g.plane_matrix(g.compose(a, b)));
                for i in 0..2 {
                    for j in 0..2 {
                        let prod = ma[i][0] * mb[0][j] + ma[i][1] * mb[1][j];
                        assert!((prod - mab[i][j]).abs() < 1e-12, "{g} {a:?} {b:?}");
                    }
                }
                // and so are the representations
                for r in [Representation::regular(&g), Representation::irrep(&g, g.reflection().is_some() as usize, 1).unwrap()] {
                    let d = r.dim();
                    let (ra, rb, rab) = (r.matrix(a), r.matrix(b), r.matrix(g.compose(a, b)));
                    for i in 0..d {
                        for j in 0..d {
                            let p: f64 = (0..d).map(|k| ra[i * d + k] * rb[k * d + j]).sum();
                            assert!((p - rab[i * d + j]).abs() < 1e-12, "{g} {} {a:?} {b:?}", r.name());
                        }
                    }
                }
            }
        }
    }
    assert!(Group::cyclic(0).is_err());
    assert!(Representation::quotient_rotations(&Group::cyclic(6).unwrap(), 4).is_err());
    assert_eq!(Representation::quotient_dihedral(&Group::dihedral(4).unwrap(), 2).unwrap().dim(), 2);
}

/// C16 and C8 at angles that are not multiples of 90°: the equivariant layer's error (from
/// interpolating the rotation) must be at least 10× below that of an unconstrained convolution.
#[test]
fn non_grid_rotations_beat_unconstrained_conv_by_10x() {
    for n in [16usize, 8] {
        for (k, ee, pe) in non_grid_rotation_errors(n).unwrap() {
            eprintln!("C{n} rotation {k}: equivariant {ee:.2e}, unconstrained {pe:.2e}, ratio {:.0}", pe / ee);
            assert!(pe >= 10.0 * ee, "C{n} element {k}: equivariant {ee:e} vs unconstrained {pe:e}");
        }
    }
}

#[test]
fn wrong_inputs_give_clear_errors() {
    let g = Group::dihedral(4).unwrap();
    let reg = FieldType::regular(&g, 2).unwrap();
    let triv = FieldType::trivial(&g, 1).unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let conv = R2Conv::new(&vs.root(), "c", &reg, &triv, ConvSpec::same(3)).unwrap();
    // wrong channel count
    let e = GTensor::new(Tensor::zeros([1, 5, 8, 8], (Kind::Float, Device::Cpu)), &reg).unwrap_err();
    assert!(e.to_string().contains("16 channels"), "{e}");
    // wrong field type
    let t = GTensor::new(Tensor::zeros([1, 1, 8, 8], (Kind::Float, Device::Cpu)), &triv).unwrap();
    let e = conv.forward(&t).err().unwrap();
    assert!(e.to_string().contains("field type mismatch in c"), "{e}");
    // a field type of another group
    let c4 = Group::cyclic(4).unwrap();
    assert!(FieldType::new(&g, vec![Representation::regular(&c4)]).is_err());
    // too small an input: an error, not a panic
    let tiny = GTensor::new(Tensor::zeros([1, 16, 1, 1], (Kind::Float, Device::Cpu)), &reg).unwrap();
    let conv_nopad = R2Conv::new(&vs.root(), "c2", &reg, &triv, ConvSpec::same(3).padding(0)).unwrap();
    assert!(conv_nopad.forward(&tiny).is_err());
}

#[test]
fn export_matches_and_eval_cache_is_consistent() {
    let g = Group::cyclic(16).unwrap();
    let ti = FieldType::new(&g, vec![Representation::trivial(&g), Representation::regular(&g)]).unwrap();
    let to = FieldType::repeat(&g, &Representation::quotient_rotations(&g, 2).unwrap(), 3).unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let mut conv = R2Conv::new(&vs.root(), "c", &ti, &to, ConvSpec::same(5)).unwrap();
    let x = GTensor::new(Tensor::randn([2, 17, 9, 9], (Kind::Float, Device::Cpu)), &ti).unwrap();
    let train = conv.forward(&x).unwrap().tensor;
    conv.set_training(false);
    let eval = conv.forward(&x).unwrap().tensor;
    let plain = conv.export().forward(&x.tensor).unwrap();
    assert!(rel_err(&eval, &train) <= 1e-6);
    assert!(rel_err(&plain, &train) <= 1e-5);
}

/// A bf16 convolution computes the f32 one to bf16 rounding (a few parts in a thousand),
/// returns bf16 (an f32 layer takes it back to f32), carries gradients to the f32
/// coefficients, and keeps the symmetry to that rounding; an f32 layer is untouched by the
/// switch's existence.
#[test]
fn bf16_convolution_matches_f32_to_its_rounding() {
    use equi::check::rel_error;
    use equi::Precision;
    let g = Group::cyclic(16).unwrap();
    let reg = FieldType::regular(&g, 2).unwrap();
    let triv = FieldType::trivial(&g, 1).unwrap();
    tch::manual_seed(3);
    let vs = nn::VarStore::new(Device::Cpu);
    let mut conv = R2Conv::new(&vs.root(), "conv", &triv, &reg, ConvSpec::same(5)).unwrap();
    assert_eq!(conv.precision(), Precision::F32);
    let x = Tensor::randn([3, 1, 16, 16], (Kind::Float, Device::Cpu));
    let run = |c: &R2Conv| c.forward(&GTensor::new(x.shallow_clone(), &triv).unwrap()).unwrap().tensor;
    let want = run(&conv);
    conv.set_precision(Precision::Bf16);
    let got = run(&conv);
    assert_eq!(got.kind(), Kind::BFloat16, "a bf16 layer hands bf16 on to the next one");
    let got = got.to_kind(Kind::Float);
    let err = rel_error(&got, &want);
    assert!(err > 0.0 && err < 2e-2, "bf16 against f32: relative error {err:e}");
    got.sum(Kind::Float).backward();
    let grad = vs.trainable_variables().iter().map(|v| f64::try_from(v.grad().abs().sum(Kind::Float)).unwrap()).sum::<f64>();
    assert!(grad.is_finite() && grad > 0.0, "no gradient through the bf16 convolution");
    let sym = exact_equivariance_error(&triv, &reg, &x, &|t| Ok(conv.forward(&GTensor::new(t.shallow_clone(), &triv)?)?.tensor.to_kind(Kind::Float))).unwrap();
    assert!(sym < 2e-2, "bf16 symmetry error {sym:e}");
    conv.set_precision(Precision::F32);
    assert_eq!(rel_error(&run(&conv), &want), 0.0);
    // An f32 layer takes a bf16 input back to f32: the same result as the rounded input in f32.
    let xb = x.to_kind(Kind::BFloat16);
    let from_bf16 = conv.forward(&GTensor::new(xb.shallow_clone(), &triv).unwrap()).unwrap().tensor;
    assert_eq!(from_bf16.kind(), Kind::Float);
    let rounded = conv.forward(&GTensor::new(xb.to_kind(Kind::Float), &triv).unwrap()).unwrap().tensor;
    assert_eq!(rel_error(&from_bf16, &rounded), 0.0);
}
