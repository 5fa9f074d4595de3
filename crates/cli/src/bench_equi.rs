//! `symgrasp bench equi`: build times, forward (train / exported) and forward+backward times of
//! representative layers and of the reference q1/q2, against a plain tch network of the same
//! shapes. Medians over `--reps` runs after one warm-up.

use anyhow::Result;
use equi::{ConvMode, ConvSpec, FieldType, GTensor, Group, R2Conv};
use learner::{EquiNet, Q1Config, Q1Net, Q2Config, Q2Net};
use serde_json::{json, Map, Value};
use std::time::Instant;
use tch::{nn, nn::Module, Device, Kind, Tensor};

#[derive(clap::Args)]
pub struct Args {
    /// timed runs per figure (after one warm-up)
    #[arg(long, default_value_t = 3)]
    reps: usize,
    /// batch sizes for the networks
    #[arg(long, value_delimiter = ',', default_value = "1,8")]
    batches: Vec<i64>,
    /// network widths: `paper` (the reference nets) or `small` (a quick run)
    #[arg(long, default_value = "paper")]
    nets: String,
    #[arg(long)]
    json: bool,
}

fn median_ms(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm-up
    let mut t = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(|a, b| a.total_cmp(b));
    Ok(t[t.len() / 2])
}

/// Clears accumulated gradients so each timed backward does the same work.
fn zero_grads(vs: &nn::VarStore) {
    for v in vs.variables().values() {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

/// A plain tch UNet with q1's channel counts (regular fields × |G|), built independently of
/// the equivariant library: the baseline exported inference is compared with.
struct RawUNet {
    conv0: nn::Conv2D,
    enc: Vec<RawBlock>,
    dec: Vec<RawBlock>,
    head1: nn::Conv2D,
    head2: nn::Conv2D,
}
struct RawBlock {
    c1: nn::Conv2D,
    c2: nn::Conv2D,
    skip: Option<nn::Conv2D>,
}
fn conv(p: &nn::Path, i: i64, o: i64, k: i64) -> nn::Conv2D {
    nn::conv2d(p, i, o, k, nn::ConvConfig { padding: (k - 1) / 2, ..Default::default() })
}
impl RawBlock {
    fn new(p: &nn::Path, i: i64, o: i64) -> RawBlock {
        RawBlock { c1: conv(&(p / "c1"), i, o, 3), c2: conv(&(p / "c2"), o, o, 3), skip: (i != o).then(|| conv(&(p / "s"), i, o, 3)) }
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        let h = self.c2.forward(&self.c1.forward(x).relu());
        let s = self.skip.as_ref().map_or_else(|| x.shallow_clone(), |c| c.forward(x));
        (h + s).relu()
    }
}
impl RawUNet {
    fn new(p: &nn::Path, fields: &[usize], order: i64) -> RawUNet {
        let c: Vec<i64> = fields.iter().map(|&f| f as i64 * order).collect();
        let mut widths = vec![(c[0], c[0])];
        for i in 1..c.len() {
            widths.push((c[i - 1], c[i]));
        }
        widths.push((c[c.len() - 1], c[c.len() - 1]));
        let enc = widths.iter().enumerate().map(|(i, &(a, b))| RawBlock::new(&(p / format!("e{i}")), a, b)).collect();
        let mut dec = Vec::new();
        let mut cur = widths[widths.len() - 1].1;
        for i in (1..widths.len()).rev() {
            let out = if i >= 2 { widths[i - 2].1 } else { c[0] };
            dec.push(RawBlock::new(&(p / format!("d{i}")), cur + widths[i - 1].1, out));
            cur = out;
        }
        RawUNet { conv0: conv(&(p / "c0"), 1, c[0], 3), enc, dec, head1: conv(&(p / "h1"), cur, fields[0] as i64, 3), head2: conv(&(p / "h2"), fields[0] as i64, 2, 1) }
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.conv0.forward(x).relu();
        let mut skips = Vec::new();
        for (i, b) in self.enc.iter().enumerate() {
            if i > 0 {
                h = h.max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false);
            }
            h = b.forward(&h);
            skips.push(h.shallow_clone());
        }
        for (j, b) in self.dec.iter().enumerate() {
            let s = &skips[skips.len() - 2 - j];
            let size = s.size();
            let up = h.upsample_bilinear2d([size[2], size[3]], false, None, None);
            h = b.forward(&Tensor::cat(&[&up, s], 1));
        }
        let l = self.head2.forward(&self.head1.forward(&h).relu());
        (l.narrow(1, 1, 1) - l.narrow(1, 0, 1)).sigmoid()
    }
}

/// A plain tch ResNet with q2's channel counts.
struct RawResNet {
    conv0: nn::Conv2D,
    blocks: Vec<RawBlock>,
    head: nn::Conv2D,
}
impl RawResNet {
    fn new(p: &nn::Path, cfg: &Q2Config) -> RawResNet {
        let c: Vec<i64> = cfg.fields.iter().map(|&f| (f * cfg.rotations) as i64).collect();
        let blocks = (1..c.len())
            .map(|i| {
                let k = if i == 1 { cfg.block_kernel as i64 } else { 3 };
                let q = &(p / format!("b{i}"));
                RawBlock { c1: conv(&(q / "c1"), c[i - 1], c[i], k), c2: conv(&(q / "c2"), c[i], c[i], k), skip: Some(conv(&(q / "s"), c[i - 1], c[i], k)) }
            })
            .collect();
        let side = (cfg.crop >> (c.len() - 1)) as i64;
        let out = (2 * cfg.primitives * cfg.angles()) as i64;
        RawResNet {
            conv0: conv(&(p / "c0"), 1, c[0], cfg.first_kernel as i64),
            blocks,
            head: nn::conv2d(p / "h", c[c.len() - 1], out, side, Default::default()),
        }
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.conv0.forward(x).relu();
        for b in &self.blocks {
            h = b.forward(&h).max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false);
        }
        self.head.forward(&h).flatten(1, -1).sigmoid()
    }
}

fn layer_bench(reps: usize, name: &str, g: &Group, fi: usize, fo: usize, k: usize, batch: i64, side: i64) -> Result<Value> {
    let ti = FieldType::regular(g, fi)?;
    let to = FieldType::regular(g, fo)?;
    let vs = nn::VarStore::new(Device::Cpu);
    let t0 = Instant::now();
    let mut c = R2Conv::new(&vs.root(), name, &ti, &to, ConvSpec::same(k))?;
    let build_ms = t0.elapsed().as_secs_f64() * 1e3;
    let x = GTensor::new(Tensor::randn([batch, ti.channels() as i64, side, side], (Kind::Float, Device::Cpu)), &ti)?;
    let train = median_ms(reps, || Ok(drop(c.forward(&x)?)))?;
    let fwd_bwd = median_ms(reps, || {
        zero_grads(&vs);
        c.forward(&x)?.tensor.sum(Kind::Float).backward();
        Ok(())
    })?;
    c.set_training(false);
    let plain = c.export();
    let exported = tch::no_grad(|| median_ms(reps, || Ok(drop(plain.forward(&x.tensor)?))))?;
    Ok(json!({"layer": name, "batch": batch, "size": side, "build_ms": build_ms,
        "forward_train_ms": train, "forward_exported_ms": exported, "forward_backward_ms": fwd_bwd}))
}

pub fn run(args: &Args, threads: usize) -> Result<()> {
    let reps = args.reps;
    let (q1cfg, q2cfg) = match args.nets.as_str() {
        "paper" => (Q1Config::paper(), Q2Config::paper()),
        "small" => (Q1Config { fields: vec![4, 8, 16, 32], head_channels: 0, ..Q1Config::paper() }, Q2Config { fields: vec![2, 4, 8, 16], ..Q2Config::paper() }),
        other => anyhow::bail!("--nets must be `paper` or `small`, got {other:?}"),
    };
    let mut nets = Map::new();
    // build the networks first, while the basis cache is cold
    let t0 = Instant::now();
    let mut q1 = Q1Net::new(&q1cfg, Device::Cpu, ConvMode::Equivariant)?;
    let q1_build = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let mut q2 = Q2Net::new(&q2cfg, Device::Cpu, ConvMode::Equivariant)?;
    let q2_build = t0.elapsed().as_secs_f64();
    let mut p1 = Q1Net::new(&q1cfg, Device::Cpu, ConvMode::Plain)?;
    q1.export_into(&mut p1)?;
    let mut p2 = Q2Net::new(&q2cfg, Device::Cpu, ConvMode::Plain)?;
    q2.export_into(&mut p2)?;
    let raw_vs = nn::VarStore::new(Device::Cpu);
    let raw1 = RawUNet::new(&(raw_vs.root() / "q1"), &q1cfg.fields, (q1cfg.rotations * if q1cfg.flip { 2 } else { 1 }) as i64);
    let raw2 = RawResNet::new(&(raw_vs.root() / "q2"), &q2cfg);
    let d4 = Group::dihedral(4)?;
    let c16 = Group::cyclic(16)?;
    let layers = vec![
        layer_bench(reps, "D4 regular 16->16 k3 @128", &d4, 16, 16, 3, 1, 128)?,
        layer_bench(reps, "C16 regular 8->16 k5 @32", &c16, 8, 16, 5, 8, 32)?,
    ];
    for &b in &args.batches {
        anyhow::ensure!(b >= 1, "batch sizes must be ≥ 1");
        let x1 = Tensor::rand([b, 1, 128, 128], (Kind::Float, Device::Cpu)) * 0.1;
        let x2 = Tensor::rand([b, 1, q2cfg.crop as i64, q2cfg.crop as i64], (Kind::Float, Device::Cpu)) * 0.1;
        q1.set_training(true);
        q2.set_training(true);
        let q1_train = median_ms(reps, || Ok(drop(q1.forward(&x1)?)))?;
        let q1_fb = median_ms(reps, || {
            zero_grads(q1.var_store());
            q1.forward(&x1)?.sum(Kind::Float).backward();
            Ok(())
        })?;
        let q2_train = median_ms(reps, || Ok(drop(q2.forward(&x2)?)))?;
        let q2_fb = median_ms(reps, || {
            zero_grads(q2.var_store());
            q2.forward(&x2)?.sum(Kind::Float).backward();
            Ok(())
        })?;
        q1.set_training(false);
        q2.set_training(false);
        let (q1_eval, q1_exp, q1_raw, q2_eval, q2_exp, q2_raw) = tch::no_grad(|| -> Result<_> {
            Ok((
                median_ms(reps, || Ok(drop(q1.forward(&x1)?)))?,
                median_ms(reps, || Ok(drop(p1.forward(&x1)?)))?,
                median_ms(reps, || Ok(drop(raw1.forward(&x1))))?,
                median_ms(reps, || Ok(drop(q2.forward(&x2)?)))?,
                median_ms(reps, || Ok(drop(p2.forward(&x2)?)))?,
                median_ms(reps, || Ok(drop(raw2.forward(&x2))))?,
            ))
        })?;
        nets.insert(format!("q1_b{b}"), json!({"forward_train_ms": q1_train, "forward_eval_cached_ms": q1_eval,
            "forward_exported_ms": q1_exp, "plain_tch_forward_ms": q1_raw, "exported_over_plain": q1_exp / q1_raw,
            "forward_backward_ms": q1_fb}));
        nets.insert(format!("q2_b{b}"), json!({"forward_train_ms": q2_train, "forward_eval_cached_ms": q2_eval,
            "forward_exported_ms": q2_exp, "plain_tch_forward_ms": q2_raw, "exported_over_plain": q2_exp / q2_raw,
            "forward_backward_ms": q2_fb}));
    }
    let out = json!({
        "threads": threads, "reps": reps, "nets": args.nets,
        "build_s": {"q1": q1_build, "q2": q2_build},
        "params": {"q1": q1.num_params(), "q2": q2.num_params()},
        "layers": layers, "networks": nets,
    });
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}
