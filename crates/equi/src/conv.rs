//! R2Conv: a convolution between two field types whose filters are linear combinations of the
//! steerable basis of each (input field, output field) pair.
//!
//! Modes:
//! - train: every forward expands the filter from the coefficients (autograd flows through);
//! - eval: the expanded filter and bias are cached until the layer is switched back to train
//!   or its weights are reloaded;
//! - plain: the layer holds an ordinary (C_out, C_in, k, k) weight and bias and no basis at
//!   all; this is what [`R2Conv::export`] produces and what an exported network is built from.

use crate::basis::{kernel_basis, KernelBasis};
use crate::error::{EquiError, Result};
use crate::field::{FieldType, GTensor};
use std::cell::RefCell;
use std::sync::Arc;
use tch::{nn, no_grad, Kind, Tensor};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConvSpec {
    pub kernel: usize,
    pub padding: usize,
    pub stride: usize,
    pub dilation: usize,
    pub bias: bool,
}

impl ConvSpec {
    /// k×k, stride 1, "same" padding (k−1)/2, bias on.
    pub fn same(kernel: usize) -> ConvSpec {
        ConvSpec { kernel, padding: (kernel.saturating_sub(1)) / 2, stride: 1, dilation: 1, bias: true }
    }
    pub fn padding(mut self, p: usize) -> Self {
        self.padding = p;
        self
    }
    pub fn stride(mut self, s: usize) -> Self {
        self.stride = s;
        self
    }
    pub fn dilation(mut self, d: usize) -> Self {
        self.dilation = d;
        self
    }
    pub fn bias(mut self, b: bool) -> Self {
        self.bias = b;
        self
    }
}

/// The number format a convolution computes in. Parameters, gradients' accumulation in the
/// optimiser and Adam stay f32; with `Bf16` the input and the dense filter are rounded to
/// bfloat16 for the convolution and its output is bf16, so what runs between two bf16
/// layers (ReLU, pooling, residual sums) is bf16 too; an `F32` layer takes any input back to
/// f32, so a network whose output layer is `F32` returns f32. On CPUs with AMX (Sapphire
/// Rapids and later) oneDNN runs bf16 convolutions several times faster than f32 (2–8× on
/// this project's layer shapes), with AVX-512 BF16 (AMD Zen 4) about twice as fast, at ~3
/// significant digits; the symmetry then holds to bf16 rounding, not to f32's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    #[default]
    F32,
    Bf16,
}

impl Precision {
    /// Whether this machine's CPU computes bf16 natively: AMX-BF16 tiles (`amx_bf16` in
    /// /proc/cpuinfo) or AVX-512 BF16 dot products (`avx512_bf16`, e.g. AMD Zen 4), where
    /// the bf16 speed-up was measured (about 2× per training grasp with AVX-512 BF16,
    /// docs/experiments.md stop 35); elsewhere (AVX2) bf16 is emulated, several times slower
    /// than f32. Read once per process: the `fast` preset asks every time it is built.
    pub fn cpu_has_native_bf16() -> bool {
        let flags = cpu_bf16_flags();
        flags.amx || flags.avx512
    }

    /// Whether the CPU has AMX-BF16 tiles (Intel Sapphire Rapids and later), the one kind of
    /// CPU where `fast`'s bf16 training grasp was measured inside the 1 s budget at the
    /// paper's k = 10 L1'' pixels (690 ms, stop 17); with AVX-512 BF16 alone it is over it
    /// (1.6–1.8 s on a Zen 4, stop 35; a median 1.25 s on a Zen 5, stop 52).
    pub fn cpu_has_amx_bf16() -> bool {
        cpu_bf16_flags().amx
    }
}

/// The CPU's bf16 instruction sets, as the `flags` lines of /proc/cpuinfo name them.
#[derive(Clone, Copy)]
struct Bf16Flags {
    amx: bool,
    avx512: bool,
}

/// /proc/cpuinfo read once per process for both questions above (neither flag where the file
/// cannot be read, e.g. off Linux: the f32 path is the safe one).
fn cpu_bf16_flags() -> Bf16Flags {
    static FLAGS: std::sync::OnceLock<Bf16Flags> = std::sync::OnceLock::new();
    *FLAGS.get_or_init(|| {
        let text = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let has = |name: &str| text.lines().any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == name));
        Bf16Flags { amx: has("amx_bf16"), avx512: has("avx512_bf16") }
    })
}

/// Whether a layer is built with a steerable basis or as a plain exported convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvMode {
    Equivariant,
    Plain,
}

/// The coefficients of all field pairs that share one (output repr, input repr) type.
struct Block {
    basis: Tensor,   // (nb, d_out, d_in, k, k)
    out_idx: Tensor, // output channels of these fields, field by field
    in_idx: Tensor,
    n_out: i64,
    n_in: i64,
    offset: i64,
    nb: i64,
}

enum Weights {
    Steerable {
        blocks: Vec<Block>,
        /// true when one block covers all channels in order (no scatter needed)
        uniform: bool,
        coeffs: Tensor,
        bias: Option<Tensor>,
        bias_expand: Option<Tensor>, // (C_out, n_bias)
        cache: RefCell<Option<(Tensor, Option<Tensor>)>>,
        training: bool,
    },
    Plain {
        weight: Tensor,
        bias: Option<Tensor>,
    },
}

/// Plain convolution weights (what inference needs, with no basis).
pub struct PlainConv {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub spec: ConvSpec,
}

impl PlainConv {
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let s = self.spec;
        Ok(x.f_conv2d(
            &self.weight,
            self.bias.as_ref(),
            [s.stride as i64],
            [s.padding as i64],
            [s.dilation as i64],
            1,
        )?)
    }
}

/// The same 4-d tensor laid out channels-last (NHWC strides, NCHW shape); no copy when it already is.
fn channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Number of random projections in a layer's `filter_probe`.
pub const PROBES: usize = 4;

pub struct R2Conv {
    name: String,
    in_type: FieldType,
    out_type: FieldType,
    spec: ConvSpec,
    weights: Weights,
    precision: Precision,
}

impl R2Conv {
    /// An equivariant convolution whose parameters live under `path` (generalised He init).
    pub fn new(path: &nn::Path, name: &str, in_type: &FieldType, out_type: &FieldType, spec: ConvSpec) -> Result<R2Conv> {
        Self::build(path, name, in_type, out_type, spec, ConvMode::Equivariant)
    }

    pub fn build(
        path: &nn::Path,
        name: &str,
        in_type: &FieldType,
        out_type: &FieldType,
        spec: ConvSpec,
        mode: ConvMode,
    ) -> Result<R2Conv> {
        let bad = |msg: String| EquiError::InvalidLayer { layer: name.to_string(), msg };
        if in_type.group() != out_type.group() {
            return Err(bad(format!("input {in_type} and output {out_type} are of different groups")));
        }
        if spec.kernel == 0 || spec.stride == 0 || spec.dilation == 0 {
            return Err(bad(format!("kernel, stride and dilation must be ≥ 1, got {spec:?}")));
        }
        let (c_in, c_out, k) = (in_type.channels() as i64, out_type.channels() as i64, spec.kernel as i64);
        let weights = match mode {
            ConvMode::Plain => Weights::Plain {
                weight: path.var("weight", &[c_out, c_in, k, k], nn::Init::Const(0.0)),
                bias: spec.bias.then(|| path.var("bias", &[c_out], nn::Init::Const(0.0))),
            },
            ConvMode::Equivariant => Self::steerable(path, name, in_type, out_type, spec)?,
        };
        Ok(R2Conv { name: name.to_string(), in_type: in_type.clone(), out_type: out_type.clone(), spec, weights, precision: Precision::F32 })
    }

    fn steerable(path: &nn::Path, name: &str, in_type: &FieldType, out_type: &FieldType, spec: ConvSpec) -> Result<Weights> {
        let device = path.device();
        let offsets = |ft: &FieldType| {
            let mut o = Vec::with_capacity(ft.fields());
            let mut acc = 0usize;
            for r in ft.reprs() {
                o.push(acc);
                acc += r.dim();
            }
            o
        };
        let (in_off, out_off) = (offsets(in_type), offsets(out_type));
        // distinct representations, by position of first appearance
        let distinct = |ft: &FieldType| {
            let mut d: Vec<usize> = Vec::new();
            for (i, r) in ft.reprs().iter().enumerate() {
                if !d.iter().any(|&j| *ft.reprs()[j] == **r) {
                    d.push(i);
                }
            }
            d
        };
        let mut blocks = Vec::new();
        let mut offset = 0i64;
        // fan-in (number of coefficients) per output field, for the initialisation
        let mut fan_in = vec![0i64; out_type.fields()];
        let mut raw: Vec<(Arc<KernelBasis>, Vec<usize>, Vec<usize>)> = Vec::new();
        for &oi in &distinct(out_type) {
            let ro = &out_type.reprs()[oi];
            let outs: Vec<usize> = (0..out_type.fields()).filter(|&f| *out_type.reprs()[f] == **ro).collect();
            for &ii in &distinct(in_type) {
                let ri = &in_type.reprs()[ii];
                let ins: Vec<usize> = (0..in_type.fields()).filter(|&f| *in_type.reprs()[f] == **ri).collect();
                let b = kernel_basis(ri, ro, spec.kernel)?;
                if b.size == 0 {
                    continue;
                }
                for &f in &outs {
                    fan_in[f] += (b.size * ins.len()) as i64;
                }
                raw.push((b, outs.clone(), ins));
            }
        }
        if raw.is_empty() {
            return Err(EquiError::InvalidLayer {
                layer: name.into(),
                msg: format!("no equivariant {}×{} kernel maps {in_type} to {out_type}", spec.kernel, spec.kernel),
            });
        }
        let mut init_std: Vec<f32> = Vec::new();
        for (b, outs, ins) in &raw {
            let chan = |fields: &[usize], off: &[usize], d: usize| {
                let v: Vec<i64> = fields.iter().flat_map(|&f| (off[f]..off[f] + d).map(|c| c as i64)).collect();
                Tensor::from_slice(&v).to_device(device)
            };
            let n = (outs.len() * ins.len() * b.size) as i64;
            for &f in outs {
                // unit-norm orthogonal basis elements: Σ w² per output channel ≈ 2 (He, ReLU gain)
                let std = (2.0 * out_type.reprs()[f].dim() as f64 / fan_in[f] as f64).sqrt() as f32;
                init_std.extend(std::iter::repeat_n(std, ins.len() * b.size));
            }
            blocks.push(Block {
                basis: b.tensor(Kind::Float, device),
                out_idx: chan(outs, &out_off, b.d_out),
                in_idx: chan(ins, &in_off, b.d_in),
                n_out: outs.len() as i64,
                n_in: ins.len() as i64,
                offset,
                nb: b.size as i64,
            });
            offset += n;
        }
        let uniform = blocks.len() == 1
            && in_type.reprs().iter().all(|r| **r == *in_type.reprs()[0])
            && out_type.reprs().iter().all(|r| **r == *out_type.reprs()[0]);
        let std = Tensor::from_slice(&init_std).to_device(device);
        let init = Tensor::randn([offset], (Kind::Float, device)) * std;
        let coeffs = path.var_copy("weights", &init);
        // bias: one scalar per invariant direction of each output field
        let (bias, bias_expand) = if spec.bias {
            let mut cols: Vec<Vec<f64>> = Vec::new();
            let c_out = out_type.channels();
            for (f, r) in out_type.reprs().iter().enumerate() {
                for v in r.invariant_basis() {
                    let mut col = vec![0.0; c_out];
                    col[out_off[f]..out_off[f] + r.dim()].copy_from_slice(&v);
                    cols.push(col);
                }
            }
            if cols.is_empty() {
                (None, None)
            } else {
                let nb = cols.len() as i64;
                let flat: Vec<f32> = cols.concat().iter().map(|&x| x as f32).collect();
                let e = Tensor::from_slice(&flat).view([nb, c_out as i64]).transpose(0, 1).contiguous().to_device(device);
                (Some(path.var("bias", &[nb], nn::Init::Const(0.0))), Some(e))
            }
        } else {
            (None, None)
        };
        Ok(Weights::Steerable { blocks, uniform, coeffs, bias, bias_expand, cache: RefCell::new(None), training: true })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn in_type(&self) -> &FieldType {
        &self.in_type
    }
    pub fn out_type(&self) -> &FieldType {
        &self.out_type
    }
    pub fn spec(&self) -> ConvSpec {
        self.spec
    }
    pub fn mode(&self) -> ConvMode {
        match self.weights {
            Weights::Steerable { .. } => ConvMode::Equivariant,
            Weights::Plain { .. } => ConvMode::Plain,
        }
    }
    /// Number of trainable scalars (coefficients and biases, or plain weights).
    pub fn num_params(&self) -> i64 {
        match &self.weights {
            Weights::Steerable { coeffs, bias, .. } => coeffs.numel() as i64 + bias.as_ref().map_or(0, |b| b.numel() as i64),
            Weights::Plain { weight, bias } => weight.numel() as i64 + bias.as_ref().map_or(0, |b| b.numel() as i64),
        }
    }
    /// One line that identifies the layer's structure, stored in weight files.
    pub fn signature(&self) -> String {
        let s = self.spec;
        format!(
            "{}: {} -> {} k{} s{} p{} d{} bias={} {:?}",
            self.name, self.in_type, self.out_type, s.kernel, s.stride, s.padding, s.dilation, s.bias, self.mode()
        )
    }

    /// The number format of the convolution itself (see [`Precision`]).
    pub fn set_precision(&mut self, p: Precision) {
        self.precision = p;
    }
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Train mode expands filters on every call; eval mode caches them.
    pub fn set_training(&mut self, train: bool) {
        if let Weights::Steerable { training, cache, .. } = &mut self.weights {
            *training = train;
            cache.replace(None);
        }
    }
    /// Forget cached filters (call after the coefficients were changed outside an optimiser step).
    pub fn invalidate(&self) {
        if let Weights::Steerable { cache, .. } = &self.weights {
            cache.replace(None);
        }
    }

    /// The dense (C_out, C_in, k, k) filter and (C_out) bias.
    pub fn expand(&self) -> (Tensor, Option<Tensor>) {
        match &self.weights {
            Weights::Plain { weight, bias } => (weight.shallow_clone(), bias.as_ref().map(|b| b.shallow_clone())),
            Weights::Steerable { blocks, uniform, coeffs, bias, bias_expand, .. } => {
                let k = self.spec.kernel as i64;
                let mut filter: Option<Tensor> = None;
                for b in blocks {
                    let w = coeffs.narrow(0, b.offset, b.n_out * b.n_in * b.nb).view([b.n_out, b.n_in, b.nb]);
                    let blk = Tensor::einsum("fgb,bpqxy->fpgqxy", &[&w, &b.basis], None::<i64>);
                    let d_out = b.basis.size()[1];
                    let d_in = b.basis.size()[2];
                    let blk = blk.reshape([b.n_out * d_out, b.n_in * d_in, k, k]);
                    if *uniform {
                        filter = Some(blk);
                    } else {
                        let base = filter.unwrap_or_else(|| {
                            Tensor::zeros(
                                [self.out_type.channels() as i64, self.in_type.channels() as i64, k, k],
                                (Kind::Float, coeffs.device()),
                            )
                        });
                        let idx = [Some(b.out_idx.view([-1, 1])), Some(b.in_idx.view([1, -1]))];
                        filter = Some(base.index_put(&idx, &blk, true));
                    }
                }
                let bias = match (bias, bias_expand) {
                    (Some(b), Some(e)) => Some(e.mv(b)),
                    _ => None,
                };
                (filter.expect("at least one block"), bias)
            }
        }
    }

    /// A fingerprint of the function this layer computes: the dense filter and bias projected
    /// onto `PROBES` fixed pseudo-random ±1 patterns, plus the filter's norm. Coefficients in
    /// basis coordinates only mean something with the basis they were trained with; a weights
    /// file stores these numbers so that loading it with another basis (another solver's choice
    /// in a degenerate eigenspace) is refused instead of silently giving other filters.
    pub fn filter_probe(&self) -> Result<Vec<f64>> {
        let _g = tch::no_grad_guard();
        let (w, b) = self.expand();
        let values = |t: &Tensor| Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1).to_device(tch::Device::Cpu));
        let mut flat = values(&w)?;
        if let Some(b) = b {
            flat.extend(values(&b)?);
        }
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut out = vec![0.0; PROBES];
        for x in &flat {
            for o in out.iter_mut() {
                // xorshift64: a fixed, platform-independent sign sequence.
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *o += if state & 1 == 1 { *x } else { -*x };
            }
        }
        out.push(flat.iter().map(|x| x * x).sum::<f64>().sqrt());
        Ok(out)
    }

    /// The plain convolution equivalent to this layer (detached copies).
    pub fn export(&self) -> PlainConv {
        let _g = tch::no_grad_guard();
        let (w, b) = self.expand();
        PlainConv { weight: w.detach().copy(), bias: b.map(|b| b.detach().copy()), spec: self.spec }
    }

    /// Copies `plain`'s weights into this layer, which must be in plain mode with the same shapes.
    pub fn load_plain(&mut self, plain: &PlainConv) -> Result<()> {
        match &mut self.weights {
            Weights::Plain { weight, bias } => {
                if weight.size() != plain.weight.size() {
                    return Err(EquiError::Shape {
                        layer: self.name.clone(),
                        msg: format!("weight {:?} vs {:?}", weight.size(), plain.weight.size()),
                    });
                }
                no_grad(|| {
                    weight.copy_(&plain.weight);
                    if let (Some(b), Some(pb)) = (bias.as_mut(), plain.bias.as_ref()) {
                        b.copy_(pb);
                    }
                });
                Ok(())
            }
            Weights::Steerable { .. } => Err(EquiError::InvalidLayer {
                layer: self.name.clone(),
                msg: "load_plain needs a layer built in plain mode".into(),
            }),
        }
    }

    pub fn forward(&self, x: &GTensor) -> Result<GTensor> {
        x.expect_type(&self.in_type, &self.name)?;
        let s = self.spec;
        let run = |w: &Tensor, b: Option<&Tensor>| -> Result<Tensor> {
            let conv = |x: &Tensor, w: &Tensor, b: Option<&Tensor>| {
                x.f_conv2d(w, b, [s.stride as i64], [s.padding as i64], [s.dilation as i64], 1)
                    .map_err(|e| EquiError::Shape { layer: self.name.clone(), msg: e.to_string() })
            };
            match self.precision {
                Precision::F32 => conv(&x.tensor.to_kind(Kind::Float), w, b),
                Precision::Bf16 => {
                    // oneDNN runs these bf16 convolutions 3.6× faster channels-last than on NCHW
                    // tensors, which it reorders on every call; the output stays channels-last,
                    // and so does everything pointwise after it, so only a network's input is
                    // copied. (f32 stays NCHW: channels-last was 1.5× faster there too on an
                    // AMX machine, but its other summation order took the paper q2's exact
                    // equivariance error from 6e-6 to 2.7e-5, and on an AVX2-only CPU it made
                    // a `fast` training grasp slower, 4569 against ~4100 ms.) The output stays bf16: the next
                    // layer would round it again anyway, and the two casts around every
                    // convolution cost as much as a convolution itself.
                    let bf = |t: &Tensor| channels_last(&t.to_kind(Kind::BFloat16));
                    conv(&bf(&x.tensor), &bf(w), b.map(|b| b.to_kind(Kind::BFloat16)).as_ref())
                }
            }
        };
        let out = match &self.weights {
            Weights::Plain { weight, bias } => run(weight, bias.as_ref())?,
            Weights::Steerable { training: true, .. } => {
                let (w, b) = self.expand();
                run(&w, b.as_ref())?
            }
            Weights::Steerable { training: false, cache, .. } => {
                if cache.borrow().is_none() {
                    let _g = tch::no_grad_guard();
                    let (w, b) = self.expand();
                    cache.replace(Some((w.detach(), b.map(|b| b.detach()))));
                }
                let c = cache.borrow();
                let (w, b) = c.as_ref().expect("filled above");
                run(w, b.as_ref())?
            }
        };
        Ok(GTensor::wrap(out, &self.out_type))
    }
}


