//! Adam with L2 weight decay and element-wise gradient clamping, as the original trains
//! (`torch.optim.Adam(lr, weight_decay)` after clamping every gradient element to ±clamp).
//! Written out here, rather than tch's `nn::Optimizer`, so that its state (moments and step
//! count) can be checkpointed and a killed run resumed exactly.

use std::path::Path;
use tch::{nn::VarStore, Tensor};

use crate::error::{LearnError, Result};

pub struct Adam {
    pub lr: f64,
    pub weight_decay: f64,
    pub clamp: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Parameter names, sorted, with their moments.
    params: Vec<(String, Tensor, Tensor, Tensor)>,
    pub step: i64,
}

impl Adam {
    pub fn new(vs: &VarStore, lr: f64, weight_decay: f64, clamp: f64) -> Adam {
        let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let params = vars
            .into_iter()
            .map(|(n, t)| {
                let m = t.zeros_like().detach();
                let v = t.zeros_like().detach();
                (n, t, m, v)
            })
            .collect();
        Adam { lr, weight_decay, clamp, beta1: 0.9, beta2: 0.999, eps: 1e-8, params, step: 0 }
    }

    pub fn zero_grad(&mut self) {
        for (_, p, _, _) in &mut self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// One update from the gradients accumulated in the parameters.
    pub fn step(&mut self) {
        self.step += 1;
        let bc1 = 1.0 - self.beta1.powi(self.step as i32);
        let bc2 = 1.0 - self.beta2.powi(self.step as i32);
        tch::no_grad(|| {
            for (_, p, m, v) in &mut self.params {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let mut g = g.clamp(-self.clamp, self.clamp);
                if self.weight_decay != 0.0 {
                    g = g + &*p * self.weight_decay;
                }
                let _ = m.g_mul_scalar_(self.beta1).g_add_(&(&g * (1.0 - self.beta1)));
                let _ = v.g_mul_scalar_(self.beta2).g_add_(&(&g * &g * (1.0 - self.beta2)));
                let denom = (&*v / bc2).sqrt() + self.eps;
                let upd = (&*m / bc1) / denom * self.lr;
                let _ = p.g_sub_(&upd);
            }
        });
    }

    /// Deep copies of the moments and the step count.
    pub fn snapshot(&self) -> (Vec<(Tensor, Tensor)>, i64) {
        (self.params.iter().map(|(_, _, m, v)| (m.copy(), v.copy())).collect(), self.step)
    }

    pub fn restore(&mut self, snap: &(Vec<(Tensor, Tensor)>, i64)) {
        tch::no_grad(|| {
            for ((_, _, m, v), (ms, vs)) in self.params.iter_mut().zip(&snap.0) {
                m.copy_(ms);
                v.copy_(vs);
            }
        });
        self.step = snap.1;
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (n, _, m, v) in &self.params {
            named.push((format!("m.{n}"), m.shallow_clone()));
            named.push((format!("v.{n}"), v.shallow_clone()));
        }
        named.push(("step".into(), Tensor::from_slice(&[self.step])));
        let tmp = path.with_extension("tmp");
        Tensor::write_safetensors(&named, &tmp).map_err(|e| LearnError::Checkpoint(format!("{}: {e}", tmp.display())))?;
        std::fs::rename(&tmp, path).map_err(|e| LearnError::Checkpoint(format!("{}: {e}", path.display())))?;
        Ok(())
    }

    /// Restores moments and step count; refuses a file for other parameters (nothing changes then).
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let bad = |m: String| LearnError::Checkpoint(format!("{}: {m}", path.display()));
        let named = Tensor::read_safetensors(path).map_err(|e| bad(format!("not a readable optimiser state: {e}")))?;
        let map: std::collections::HashMap<String, Tensor> = named.into_iter().collect();
        let step = map.get("step").ok_or_else(|| bad("no step counter".into()))?.int64_value(&[0]);
        for (n, p, _, _) in &self.params {
            for k in ["m", "v"] {
                let t = map.get(&format!("{k}.{n}")).ok_or_else(|| bad(format!("no state for parameter {n}")))?;
                if t.size() != p.size() {
                    return Err(bad(format!("parameter {n}: shape {:?} vs {:?}", t.size(), p.size())));
                }
            }
        }
        tch::no_grad(|| {
            for (n, _, m, v) in &mut self.params {
                m.copy_(&map[&format!("m.{n}")]);
                v.copy_(&map[&format!("v.{n}")]);
            }
        });
        self.step = step;
        Ok(())
    }
}
