//! SymGrasp's two equivariant networks.
//!
//! - q1: a D4-equivariant residual UNet over the heightmap, one Q value per pixel, bounded in
//!   (0, 1) by the paper's two-way softmax head (= sigmoid(l1 − l0)).
//! - q2: a C16-equivariant ResNet over a crop around the chosen pixel, with a C16/C2 quotient
//!   head: 8 Q values for the grasp angles iπ/8 (per primitive).
//!
//! Both are built in [`ConvMode::Equivariant`] for training or in [`ConvMode::Plain`] to run
//! exported weights with no kernel basis at all; `export()` turns one into the other.

use equi::{weights, ConvMode, ConvSpec, EquiError, FieldType, GTensor, Group, Pointwise, R2Conv, Representation, Result};
use std::collections::HashMap;
use std::path::Path;
use tch::{nn, Device, Tensor};

/// conv → ReLU → conv, plus the skip (identity if the field types agree, else a k×k R2Conv),
/// then ReLU: the original's `EquiResBlock`.
pub struct ResBlock {
    conv1: R2Conv,
    relu1: Pointwise,
    conv2: R2Conv,
    skip: Option<R2Conv>,
    relu2: Pointwise,
}

impl ResBlock {
    pub fn new(p: &nn::Path, name: &str, in_type: &FieldType, hid: &FieldType, k: usize, mode: ConvMode) -> Result<ResBlock> {
        let spec = ConvSpec::same(k);
        Ok(ResBlock {
            conv1: R2Conv::build(&(p / "conv1"), &format!("{name}.conv1"), in_type, hid, spec, mode)?,
            relu1: Pointwise::relu(&format!("{name}.relu1"), hid)?,
            conv2: R2Conv::build(&(p / "conv2"), &format!("{name}.conv2"), hid, hid, spec, mode)?,
            skip: if in_type == hid {
                None
            } else {
                Some(R2Conv::build(&(p / "skip"), &format!("{name}.skip"), in_type, hid, spec, mode)?)
            },
            relu2: Pointwise::relu(&format!("{name}.relu2"), hid)?,
        })
    }
    pub fn forward(&self, x: &GTensor) -> Result<GTensor> {
        let h = self.relu1.forward(&self.conv1.forward(x)?)?;
        let h = self.conv2.forward(&h)?;
        let s = match &self.skip {
            Some(c) => c.forward(x)?,
            None => x.shallow_clone(),
        };
        let sum = GTensor::new(&h.tensor + &s.tensor, &h.ftype)?;
        self.relu2.forward(&sum)
    }
    fn convs(&self) -> Vec<&R2Conv> {
        let mut v = vec![&self.conv1, &self.conv2];
        v.extend(self.skip.iter());
        v
    }
    fn convs_mut(&mut self) -> Vec<&mut R2Conv> {
        let mut v = vec![&mut self.conv1, &mut self.conv2];
        v.extend(self.skip.iter_mut());
        v
    }
}

/// Metadata key of the per-layer filter probes in a weights file.
const FILTER_PROBES: &str = "filter_probes";

/// Detached copies of a store's variables, sorted by name.
pub fn copy_vars(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = vs.variables().into_iter().map(|(n, t)| (n, t.detach().copy())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Copies `from` back into the store's variables of the same names.
pub fn paste_vars(vs: &nn::VarStore, from: &[(String, Tensor)]) {
    let vars = vs.variables();
    tch::no_grad(|| {
        for (n, t) in from {
            if let Some(mut dst) = vars.get(n).map(|d| d.shallow_clone()) {
                dst.copy_(t);
            }
        }
    });
}

/// Structure shared by both networks: a list of convolutions whose modes can be switched,
/// which can be saved, loaded and exported.
pub trait EquiNet {
    fn convs(&self) -> Vec<&R2Conv>;
    fn convs_mut(&mut self) -> Vec<&mut R2Conv>;
    fn var_store(&self) -> &nn::VarStore;
    fn var_store_mut(&mut self) -> &mut nn::VarStore;

    fn set_training(&mut self, train: bool) {
        self.convs_mut().into_iter().for_each(|c| c.set_training(train));
    }
    /// The number format of every convolution but the output layer (listed last), which stays
    /// f32: a bf16 result keeps ~3 significant digits, and at τ_test = 0.002 a Q value rounded
    /// by 0.0015 moves its Boltzmann logit by ~0.75. The output layers are the cheapest anyway.
    fn set_precision(&mut self, p: equi::Precision) {
        let mut convs = self.convs_mut();
        let out = convs.pop();
        convs.into_iter().for_each(|c| c.set_precision(p));
        if let Some(c) = out {
            c.set_precision(equi::Precision::F32);
        }
    }
    fn num_params(&self) -> i64 {
        self.convs().iter().map(|c| c.num_params()).sum()
    }
    fn signature(&self) -> Vec<String> {
        self.convs().iter().map(|c| c.signature()).collect()
    }
    /// Every layer's `filter_probe`, one line per layer.
    fn filter_probes(&self) -> Result<Vec<Vec<f64>>> {
        self.convs().iter().map(|c| c.filter_probe()).collect()
    }
    /// Why the stored probes (`filter_probes` metadata) do not match this network's filters,
    /// naming the first layer that differs; `None` when they match.
    fn probe_mismatch(&self, stored: &str) -> Result<Option<String>> {
        let now = self.filter_probes()?;
        let lines: Vec<&str> = stored.lines().collect();
        if lines.len() != now.len() {
            return Ok(Some(format!("{} filter probes for {} layers", lines.len(), now.len())));
        }
        for (i, (line, mine)) in lines.iter().zip(&now).enumerate() {
            let theirs: Vec<f64> = line.split_whitespace().filter_map(|v| v.parse().ok()).collect();
            let tol = 1e-3 * mine.last().copied().unwrap_or(0.0) + 1e-6;
            if theirs.len() != mine.len() || theirs.iter().zip(mine).any(|(a, b)| (a - b).abs() > tol) {
                return Ok(Some(format!(
                    "layer `{}` computes other filters than when it was saved: the file's kernel basis differs from \
                     this build's (bases of degenerate spaces depend on the linear-algebra library)",
                    self.convs()[i].name()
                )));
            }
        }
        Ok(None)
    }
    /// Saves the variables with the signature and the filter probes (see `load`).
    fn save(&self, path: &Path) -> Result<()> {
        let probes: Vec<String> =
            self.filter_probes()?.iter().map(|p| p.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(" ")).collect();
        let extra = HashMap::from([(FILTER_PROBES.to_string(), probes.join("\n"))]);
        weights::save(self.var_store(), &self.signature(), &extra, path)
    }
    /// Loads a weights file. Besides the checks of `weights::load` (structure, names, shapes,
    /// finite values), the filters the loaded coefficients give with this build's kernel bases
    /// must match the probes stored at save time; otherwise the previous weights are put back
    /// and the file is refused, naming the first layer that differs. Files written without
    /// probes load unchecked.
    fn load(&mut self, path: &Path) -> Result<()> {
        let sig = self.signature();
        let before = copy_vars(self.var_store());
        let meta = weights::load(self.var_store_mut(), &sig, path)?;
        self.convs().iter().for_each(|c| c.invalidate());
        let Some(stored) = meta.get(FILTER_PROBES) else { return Ok(()) };
        let problem = self.probe_mismatch(stored);
        if !matches!(problem, Ok(None)) {
            paste_vars(self.var_store(), &before);
            self.convs().iter().for_each(|c| c.invalidate());
        }
        match problem? {
            Some(msg) => Err(EquiError::Weights { path: path.display().to_string(), msg }),
            None => Ok(()),
        }
    }
    /// Copies every layer's expanded filter into `plain`, a network of the same configuration
    /// built in plain mode.
    fn export_into(&self, plain: &mut Self) -> Result<()> {
        let src = self.convs();
        let dst = plain.convs_mut();
        if src.len() != dst.len() {
            return Err(EquiError::InvalidLayer { layer: "export".into(), msg: "networks differ".into() });
        }
        for (s, d) in src.into_iter().zip(dst) {
            d.load_plain(&s.export())?;
        }
        Ok(())
    }
}

fn group_of(n: usize, flip: bool) -> Result<Group> {
    if flip {
        Group::dihedral(n)
    } else {
        Group::cyclic(n)
    }
}

fn input_tensor(x: &Tensor, ft: &FieldType, net: &str, check: impl Fn(i64, i64) -> Option<String>) -> Result<GTensor> {
    let s = x.size();
    if s.len() != 4 || s[1] != 1 {
        return Err(EquiError::Shape { layer: net.into(), msg: format!("expected a (B, 1, H, W) image, got shape {s:?}") });
    }
    if let Some(msg) = check(s[2], s[3]) {
        return Err(EquiError::Shape { layer: net.into(), msg });
    }
    if x.isfinite().logical_not().any().int64_value(&[]) != 0 {
        return Err(EquiError::Shape { layer: net.into(), msg: "input holds NaN or infinite values".into() });
    }
    GTensor::new(x.shallow_clone(), ft)
}

// ---------------------------------------------------------------------------------------------

/// q1: the equivariant residual UNet (`EquResUReg` of the original).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Q1Config {
    /// number of rotations of the group (4 in the paper)
    pub rotations: usize,
    /// dihedral (with reflections) if true, cyclic otherwise
    pub flip: bool,
    /// regular fields per stage, finest first (paper: 16, 32, 64, 128)
    pub fields: Vec<usize>,
    pub kernel: usize,
    /// Scalar channels of the head's hidden layer (regular → trivial conv, ReLU, 1×1 to the
    /// two logits); 0 means `fields[0]`, as in the original (16). Why a key of its own: with
    /// `fields[0]` = 2 the whole Q map hangs on two ReLU channels, which were under 10 %
    /// active in 7 of 32 initialisations (a constant map) and tie every pixel where both are
    /// off.
    #[serde(default)]
    pub head_channels: usize,
}

impl Q1Config {
    pub fn paper() -> Q1Config {
        Q1Config { rotations: 4, flip: true, fields: vec![16, 32, 64, 128], kernel: 3, head_channels: 16 }
    }

    /// The head's hidden scalar channels (`head_channels`, or `fields[0]` when 0).
    pub fn head_width(&self) -> usize {
        if self.head_channels == 0 { self.fields[0] } else { self.head_channels }
    }
}

pub struct Q1Net {
    vs: nn::VarStore,
    conv0: R2Conv,
    relu0: Pointwise,
    enc: Vec<ResBlock>, // enc[0] at full resolution, then one per pooled level
    pools: Vec<Pointwise>,
    ups: Vec<Pointwise>,
    dec: Vec<ResBlock>,
    head1: R2Conv,
    head_relu: Pointwise,
    head2: R2Conv,
    in_type: FieldType,
    levels: usize,
}

impl Q1Net {
    pub fn new(cfg: &Q1Config, device: Device, mode: ConvMode) -> Result<Q1Net> {
        let f = &cfg.fields;
        if f.len() < 2 || f.contains(&0) {
            return Err(EquiError::InvalidLayer { layer: "q1".into(), msg: format!("need ≥ 2 non-zero stage widths, got {f:?}") });
        }
        let g = group_of(cfg.rotations, cfg.flip)?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let reg = |n| FieldType::regular(&g, n);
        let in_type = FieldType::trivial(&g, 1)?;
        let k = cfg.kernel;
        let t0 = reg(f[0])?;
        let conv0 = R2Conv::build(&(&root / "conv0"), "q1.conv0", &in_type, &t0, ConvSpec::same(k), mode)?;
        let relu0 = Pointwise::relu("q1.relu0", &t0)?;
        // encoder: f0→f0 at full resolution, then f0→f1, f1→f2, ..., f_last→f_last
        let mut widths = vec![(f[0], f[0])];
        for i in 1..f.len() {
            widths.push((f[i - 1], f[i]));
        }
        widths.push((f[f.len() - 1], f[f.len() - 1]));
        let levels = widths.len(); // number of resolutions
        let mut enc = Vec::new();
        let mut pools = Vec::new();
        for (i, &(a, b)) in widths.iter().enumerate() {
            if i > 0 {
                pools.push(Pointwise::max_pool(&format!("q1.pool{i}"), &reg(a)?, 2)?);
            }
            enc.push(ResBlock::new(&(&root / format!("enc{i}")), &format!("q1.enc{i}"), &reg(a)?, &reg(b)?, k, mode)?);
        }
        // decoder: at level i (from coarse), upsample, concat with the encoder output of level
        // i−1, ResBlock to the width one stage finer.
        let mut ups = Vec::new();
        let mut dec = Vec::new();
        let mut cur = widths[levels - 1].1;
        for i in (1..levels).rev() {
            let skip = widths[i - 1].1;
            let out = if i >= 2 { widths[i - 2].1 } else { f[0] };
            ups.push(Pointwise::upsample(&format!("q1.up{i}"), &reg(cur)?, 2)?);
            dec.push(ResBlock::new(&(&root / format!("dec{i}")), &format!("q1.dec{i}"), &reg(cur + skip)?, &reg(out)?, k, mode)?);
            cur = out;
        }
        let triv = FieldType::trivial(&g, cfg.head_width())?;
        let head1 = R2Conv::build(&(&root / "head1"), "q1.head1", &reg(cur)?, &triv, ConvSpec::same(k), mode)?;
        let head_relu = Pointwise::relu("q1.head_relu", &triv)?;
        let head2 = R2Conv::build(&(&root / "head2"), "q1.head2", &triv, &FieldType::trivial(&g, 2)?, ConvSpec::same(1), mode)?;
        Ok(Q1Net { vs, conv0, relu0, enc, pools, ups, dec, head1, head_relu, head2, in_type, levels })
    }

    /// Q values (B, 1, H, W) in (0, 1) for heightmaps (B, 1, H, W); H and W must be divisible
    /// by 2^(levels−1).
    pub fn forward(&self, heightmap: &Tensor) -> Result<Tensor> {
        Ok(self.forward_logits(heightmap)?.sigmoid())
    }

    /// The logits l1 − l0 behind `forward` (Q = sigmoid of them), for losses on logits.
    pub fn forward_logits(&self, heightmap: &Tensor) -> Result<Tensor> {
        self.forward_traced(heightmap, &mut |_, _| {})
    }

    /// The fraction of positive activations after every ReLU'd stage (stem, encoder and
    /// decoder blocks, head), for finding dead units: a stage at 0 passes nothing on, and the
    /// Q map behind it is constant.
    pub fn stage_activity(&self, heightmap: &Tensor) -> Result<Vec<(String, f64)>> {
        let mut out = Vec::new();
        tch::no_grad(|| {
            self.forward_traced(heightmap, &mut |name, t| {
                out.push((name.to_string(), t.gt(0.0).to_kind(tch::Kind::Float).mean(tch::Kind::Float).double_value(&[])));
            })
            .map(drop)
        })?;
        Ok(out)
    }

    /// `forward_logits`, calling `trace` with each ReLU'd stage's output.
    fn forward_traced(&self, heightmap: &Tensor, trace: &mut dyn FnMut(&str, &Tensor)) -> Result<Tensor> {
        let div = 1i64 << (self.levels - 1);
        let x = input_tensor(heightmap, &self.in_type, "q1", |h, w| {
            (h % div != 0 || w % div != 0).then(|| format!("image size {h}×{w} must be divisible by {div}"))
        })?;
        let mut h = self.relu0.forward(&self.conv0.forward(&x)?)?;
        trace("stem", &h.tensor);
        let mut skips = Vec::new();
        for (i, block) in self.enc.iter().enumerate() {
            if i > 0 {
                h = self.pools[i - 1].forward(&h)?;
            }
            h = block.forward(&h)?;
            trace(&format!("enc{i}"), &h.tensor);
            skips.push(h.shallow_clone());
        }
        for (j, block) in self.dec.iter().enumerate() {
            let level = self.levels - 1 - j; // the level h is at
            let up = self.ups[j].forward(&h)?;
            h = block.forward(&GTensor::cat(&[&up, &skips[level - 1]])?)?;
            trace(&format!("dec{level}"), &h.tensor);
        }
        let hidden = self.head_relu.forward(&self.head1.forward(&h)?)?;
        trace("head", &hidden.tensor);
        let logits = self.head2.forward(&hidden)?;
        // two-way softmax, keep channel 1: sigmoid(l1 − l0)
        let l = &logits.tensor;
        Ok(l.narrow(1, 1, 1) - l.narrow(1, 0, 1))
    }
}

impl EquiNet for Q1Net {
    fn convs(&self) -> Vec<&R2Conv> {
        let mut v = vec![&self.conv0];
        self.enc.iter().for_each(|b| v.extend(b.convs()));
        self.dec.iter().for_each(|b| v.extend(b.convs()));
        v.push(&self.head1);
        v.push(&self.head2);
        v
    }
    fn convs_mut(&mut self) -> Vec<&mut R2Conv> {
        let mut v = vec![&mut self.conv0];
        self.enc.iter_mut().for_each(|b| v.extend(b.convs_mut()));
        self.dec.iter_mut().for_each(|b| v.extend(b.convs_mut()));
        v.push(&mut self.head1);
        v.push(&mut self.head2);
        v
    }
    fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }
    fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }
}

// ---------------------------------------------------------------------------------------------

/// q2: the equivariant ResNet over a crop (`EquShiftQ2ResN` of the original).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Q2Config {
    /// rotations of the cyclic group: 2 × the number of grasp angles in [0, π) (paper: 16)
    pub rotations: usize,
    /// regular fields: first conv, then one ResBlock per entry (paper: 8, 16, 32, 64)
    pub fields: Vec<usize>,
    pub first_kernel: usize,
    /// kernel of the first ResBlock (paper: 5); later blocks use 3
    pub block_kernel: usize,
    /// crop side in pixels (paper: 32)
    pub crop: usize,
    /// number of action primitives sharing the network (paper: 2; the agent uses primitive 0)
    pub primitives: usize,
    /// Extra outputs after the primitives, each a logit per angle like a Q value: the
    /// auxiliary outcome heads (`agent.aux_outcome_weight`; 0 = none, the paper).
    #[serde(default)]
    pub aux_outputs: usize,
}

impl Q2Config {
    pub fn paper() -> Q2Config {
        Q2Config { rotations: 16, fields: vec![8, 16, 32, 64], first_kernel: 7, block_kernel: 5, crop: 32, primitives: 2, aux_outputs: 0 }
    }
    /// Number of Q values per primitive: the grasp angles iπ/(rotations/2).
    pub fn angles(&self) -> usize {
        self.rotations / 2
    }
}

pub struct Q2Net {
    vs: nn::VarStore,
    cfg: Q2Config,
    conv0: R2Conv,
    relu0: Pointwise,
    blocks: Vec<ResBlock>,
    pools: Vec<Pointwise>,
    head: R2Conv,
    in_type: FieldType,
}

impl Q2Net {
    pub fn new(cfg: &Q2Config, device: Device, mode: ConvMode) -> Result<Q2Net> {
        let f = &cfg.fields;
        let bad = |msg: String| EquiError::InvalidLayer { layer: "q2".into(), msg };
        if f.len() < 2 || f.contains(&0) {
            return Err(bad(format!("need ≥ 2 non-zero widths, got {f:?}")));
        }
        if cfg.rotations % 2 != 0 || cfg.rotations < 2 {
            return Err(bad(format!("rotations must be even (C_n/C_2 head), got {}", cfg.rotations)));
        }
        let pools = f.len() - 1;
        let div = 1usize << pools;
        if cfg.crop % div != 0 || cfg.crop / div == 0 {
            return Err(bad(format!("crop {} must be a positive multiple of {div}", cfg.crop)));
        }
        if cfg.primitives == 0 {
            return Err(bad("primitives must be ≥ 1 (one Q-map per gripper primitive)".into()));
        }
        let g = Group::cyclic(cfg.rotations)?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let reg = |n| FieldType::regular(&g, n);
        let in_type = FieldType::trivial(&g, 1)?;
        let conv0 = R2Conv::build(&(&root / "conv0"), "q2.conv0", &in_type, &reg(f[0])?, ConvSpec::same(cfg.first_kernel), mode)?;
        let relu0 = Pointwise::relu("q2.relu0", &reg(f[0])?)?;
        let mut blocks = Vec::new();
        let mut pool_layers = Vec::new();
        for i in 1..f.len() {
            let k = if i == 1 { cfg.block_kernel } else { 3 };
            blocks.push(ResBlock::new(&(&root / format!("block{i}")), &format!("q2.block{i}"), &reg(f[i - 1])?, &reg(f[i])?, k, mode)?);
            pool_layers.push(Pointwise::max_pool(&format!("q2.pool{i}"), &reg(f[i])?, 2)?);
        }
        let quotient = Representation::quotient_rotations(&g, 2)?;
        let out = FieldType::repeat(&g, &quotient, 2 * (cfg.primitives + cfg.aux_outputs))?;
        let final_side = cfg.crop / div;
        let head = R2Conv::build(&(&root / "head"), "q2.head", &reg(f[f.len() - 1])?, &out, ConvSpec::same(final_side).padding(0), mode)?;
        Ok(Q2Net { vs, cfg: cfg.clone(), conv0, relu0, blocks, pools: pool_layers, head, in_type })
    }

    pub fn config(&self) -> &Q2Config {
        &self.cfg
    }

    /// Q values (B, primitives + aux_outputs, angles) in (0, 1) for crops (B, 1, crop, crop).
    pub fn forward(&self, crop: &Tensor) -> Result<Tensor> {
        Ok(self.forward_logits(crop)?.sigmoid())
    }

    /// The logits behind `forward` (Q = sigmoid of them), for losses on logits.
    pub fn forward_logits(&self, crop: &Tensor) -> Result<Tensor> {
        let c = self.cfg.crop as i64;
        let x = input_tensor(crop, &self.in_type, "q2", |h, w| {
            (h != c || w != c).then(|| format!("crop must be {c}×{c}, got {h}×{w}"))
        })?;
        let mut h = self.relu0.forward(&self.conv0.forward(&x)?)?;
        for (b, p) in self.blocks.iter().zip(&self.pools) {
            h = p.forward(&b.forward(&h)?)?;
        }
        let out = self.head.forward(&h)?.tensor; // (B, 2·P·A, 1, 1)
        let (p, a) = ((self.cfg.primitives + self.cfg.aux_outputs) as i64, self.cfg.angles() as i64);
        let l = out.view([-1, 2, p, a]);
        Ok(l.select(1, 1) - l.select(1, 0))
    }
}

impl EquiNet for Q2Net {
    fn convs(&self) -> Vec<&R2Conv> {
        let mut v = vec![&self.conv0];
        self.blocks.iter().for_each(|b| v.extend(b.convs()));
        v.push(&self.head);
        v
    }
    fn convs_mut(&mut self) -> Vec<&mut R2Conv> {
        let mut v = vec![&mut self.conv0];
        self.blocks.iter_mut().for_each(|b| v.extend(b.convs_mut()));
        v.push(&mut self.head);
        v
    }
    fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }
    fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }
}
