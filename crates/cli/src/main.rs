fn main(){ let t = tch::Tensor::from_slice(&[1f32,2.]); println!("{}", f64::try_from(t.sum(tch::Kind::Float)).unwrap()); }
