//! Kernel bases: sizes equal e2cnn's, spans equal e2cnn's sampled bases, filters are equivariant.

mod common;
use common::*;
use equi::basis::kernel_basis;
use equi::Group;
use tch::{Kind, Tensor};

const CASES: [(&str, usize, &str, &str, usize); 8] = [
    ("D4", 3, "trivial", "regular", 6),
    ("D4", 3, "regular", "regular", 48),
    ("D4", 3, "regular", "trivial", 6),
    ("D4", 1, "trivial", "trivial", 1),
    ("C16", 7, "trivial", "regular", 18),
    ("C16", 5, "regular", "regular", 176),
    ("C16", 3, "regular", "regular", 96),
    ("C16", 4, "regular", "quotient", 40),
];

#[test]
fn basis_sizes_match_e2cnn() {
    for (g, k, i, o, n) in CASES {
        let grp = group(g);
        let b = kernel_basis(&repr(&grp, i), &repr(&grp, o), k).unwrap();
        assert_eq!(b.size, n, "{g} k{k} {i}->{o}");
    }
    // the C16 k3 regular<->trivial pairs of section 4.4
    let c16 = group("C16");
    assert_eq!(kernel_basis(&repr(&c16, "trivial"), &repr(&c16, "regular"), 3).unwrap().size, 6);
    assert_eq!(kernel_basis(&repr(&c16, "regular"), &repr(&c16, "trivial"), 3).unwrap().size, 6);
}

fn orthonormal_rows(m: &Tensor) -> Tensor {
    let (_u, s, v) = m.svd(true, true);
    let smax = s.max().double_value(&[]);
    let keep = s.gt(smax * 1e-6).nonzero().squeeze_dim(1);
    v.transpose(0, 1).index_select(0, &keep)
}

#[test]
fn basis_spans_e2cnn_sampled_basis() {
    let Some(dir) = shared_dir() else {
        // scripts/test.sh sets this where ../shared exists: then a miss is a wrong path.
        assert!(std::env::var_os("SYMGRASP_SHARED_REQUIRED").is_none(), "../shared is present but ../shared/reference/e2cnn-basis is not found");
        eprintln!("skipped: ../shared/reference/e2cnn-basis not present");
        return;
    };
    for (g, k, i, o, n) in CASES {
        let grp = group(g);
        let file = dir.join(format!("{g}_k{k}_{i}_{o}.npy"));
        let reference = Tensor::read_npy(&file).unwrap().to_kind(Kind::Double);
        assert_eq!(reference.size()[0] as usize, n, "{file:?}");
        let mine = kernel_basis(&repr(&grp, i), &repr(&grp, o), k).unwrap().tensor(Kind::Double, tch::Device::Cpu);
        assert_eq!(mine.size()[1..], reference.size()[1..], "{file:?} shapes");
        let a = orthonormal_rows(&mine.flatten(1, -1));
        let b = orthonormal_rows(&reference.flatten(1, -1));
        assert_eq!(a.size()[0], b.size()[0], "{file:?}: dimension of the spans");
        // residual of each space projected on the other
        let res_ab = (&b - b.mm(&a.transpose(0, 1)).mm(&a)).norm().double_value(&[]);
        let res_ba = (&a - a.mm(&b.transpose(0, 1)).mm(&b)).norm().double_value(&[]);
        assert!(res_ab < 1e-4 && res_ba < 1e-4, "{file:?}: span residuals {res_ab:e} {res_ba:e}");
    }
}

/// Every basis filter satisfies K(g·y) = ρ_out(g) K(y) ρ_in(g)⁻¹ on the grid for the grid-exact
/// elements of D4 and of C16 (its C4 subgroup).
#[test]
fn basis_filters_are_equivariant_on_the_grid() {
    for (gname, k, i, o, _) in CASES {
        let grp: Group = group(gname);
        let (ri, ro) = (repr(&grp, i), repr(&grp, o));
        let b = kernel_basis(&ri, &ro, k).unwrap().tensor(Kind::Double, tch::Device::Cpu);
        for g in grp.elements() {
            let Some(grid) = grp.grid_action(g) else { continue };
            // (T_g K)(y) = ρ_out(g) K(g⁻¹y) ρ_in(g)⁻¹ must equal K
            let moved = grid.apply(&b);
            let mo = Tensor::from_slice(ro.matrix(g)).view([ro.dim() as i64, -1]);
            let mi = Tensor::from_slice(ri.matrix(g)).view([ri.dim() as i64, -1]);
            let t = Tensor::einsum("op,bpqxy,iq->boixy", &[&mo, &moved, &mi], None::<i64>);
            let err = rel_err(&t, &b);
            assert!(err < 1e-9, "{gname} k{k} {i}->{o} element {g:?}: {err:e}");
        }
    }
}
