//! Shared helpers of the integration tests.
#![allow(dead_code)]

use equi::{Group, Repr, Representation};
use std::path::PathBuf;

/// The shared reference folder (../shared from the repository root), or None when absent.
pub fn shared_dir() -> Option<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../..");
    let d = root.join("shared/reference/e2cnn-basis");
    d.is_dir().then_some(d)
}

pub fn group(name: &str) -> Group {
    let (kind, n) = name.split_at(1);
    let n: usize = n.parse().unwrap();
    match kind {
        "C" => Group::cyclic(n).unwrap(),
        "D" => Group::dihedral(n).unwrap(),
        _ => panic!("group {name}"),
    }
}

pub fn repr(g: &Group, name: &str) -> Repr {
    match name {
        "trivial" => Representation::trivial(g),
        "regular" => Representation::regular(g),
        "quotient" => Representation::quotient_rotations(g, 2).unwrap(),
        _ => panic!("repr {name}"),
    }
}

/// max |a − b| / max |b|
pub fn rel_err(a: &tch::Tensor, b: &tch::Tensor) -> f64 {
    let num = (a - b).abs().max().double_value(&[]);
    let den = b.abs().max().double_value(&[]).max(1e-12);
    num / den
}
