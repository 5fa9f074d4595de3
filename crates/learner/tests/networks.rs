//! The reference networks: parameter counts, end-to-end equivariance, export, save/load.

use equi::check::{exact_equivariance_error, rel_error};
use equi::{ConvMode, FieldType, Group};
use learner::{EquiNet, Q1Config, Q1Net, Q2Config, Q2Net};
use tch::{Device, Kind, Tensor};

mod common;
// Each test holds `torch_rng` throughout, so that a seeded test's weights and inputs are the
// same draws on every run (another test's draws falling between a seed and the weights once
// gave the bf16 test a network its rounding bound was not measured on).
use common::torch_rng;

fn small_q1() -> Q1Config {
    Q1Config { fields: vec![2, 3, 4, 4], head_channels: 0, ..Q1Config::paper() }
}
fn small_q2() -> Q2Config {
    Q2Config { fields: vec![2, 3, 3, 4], ..Q2Config::paper() }
}

#[test]
fn paper_parameter_counts() {
    let _rng = torch_rng();
    let q1 = Q1Net::new(&Q1Config::paper(), Device::Cpu, ConvMode::Equivariant).unwrap();
    assert_eq!(q1.num_params(), 6_048_738);
    let q2 = Q2Net::new(&Q2Config::paper(), Device::Cpu, ConvMode::Equivariant).unwrap();
    assert_eq!(q2.num_params(), 1_083_884);
}

#[test]
fn q1_is_d4_equivariant_end_to_end() {
    let _rng = torch_rng();
    // f32 rounding through the paper's deep UNet reads 1.0e-5 to 1.2e-5 (it varies with
    // libtorch's threaded reduction order even when seeded), so the bound is 1e-4: still four
    // orders of magnitude below the O(0.1) relative error of a broken symmetry.
    tch::manual_seed(0);
    for cfg in [small_q1(), Q1Config { head_channels: 5, ..small_q1() }, Q1Config::paper()] {
        let q1 = Q1Net::new(&cfg, Device::Cpu, ConvMode::Equivariant).unwrap();
        let d4 = Group::dihedral(4).unwrap();
        let t = FieldType::trivial(&d4, 1).unwrap();
        let x = Tensor::rand([2, 1, 32, 32], (Kind::Float, Device::Cpu)) * 0.1;
        let err = tch::no_grad(|| exact_equivariance_error(&t, &t, &x, &|x| q1.forward(x)).unwrap());
        assert!(err <= 1e-4, "q1 {:?}: {err:e}", cfg.fields);
    }
}

/// `head_channels` widens only the head's hidden scalar layer; a config without the key (a run
/// saved before it existed) keeps the old head, `fields[0]` channels wide.
#[test]
fn q1_head_width_is_its_own_key() {
    let _rng = torch_rng();
    let old: Q1Config = toml::from_str("rotations = 4\nflip = true\nfields = [2, 3, 4, 4]\nkernel = 3\n").unwrap();
    assert_eq!(old, small_q1());
    assert_eq!(old.head_width(), 2);
    let params = |head_channels| {
        Q1Net::new(&Q1Config { head_channels, ..old.clone() }, Device::Cpu, ConvMode::Equivariant).unwrap().num_params()
    };
    let narrow = params(0);
    assert_eq!(params(2), narrow);
    // Each extra hidden scalar adds the same parameters (its head1 coefficients and bias, one
    // weight per logit in head2): the count grows linearly, nothing else changes.
    let (plus7, plus14) = (params(9) - narrow, params(16) - narrow);
    assert!(plus7 > 0 && plus14 == 2 * plus7, "{narrow} → +7: {plus7}, +14: {plus14}");
}

#[test]
fn q2_rotating_the_crop_by_90_degrees_shifts_the_angles_by_4() {
    let _rng = torch_rng();
    for cfg in [small_q2(), Q2Config::paper()] {
        let q2 = Q2Net::new(&cfg, Device::Cpu, ConvMode::Equivariant).unwrap();
        let x = Tensor::rand([3, 1, 32, 32], (Kind::Float, Device::Cpu)) * 0.1;
        tch::no_grad(|| {
            let y = q2.forward(&x).unwrap();
            assert_eq!(y.size(), vec![3, 2, 8]);
            for quarter in 1..4 {
                let yr = q2.forward(&x.rot90(quarter, [2, 3])).unwrap();
                let want = y.roll([4 * quarter], [2]);
                let err = rel_error(&yr, &want);
                assert!(err <= 1e-5, "q2 {:?} quarter {quarter}: {err:e}", cfg.fields);
            }
        });
    }
}

#[test]
fn exported_networks_match() {
    let _rng = torch_rng();
    let x = Tensor::rand([2, 1, 32, 32], (Kind::Float, Device::Cpu)) * 0.1;
    let mut q1 = Q1Net::new(&small_q1(), Device::Cpu, ConvMode::Equivariant).unwrap();
    let mut p1 = Q1Net::new(&small_q1(), Device::Cpu, ConvMode::Plain).unwrap();
    q1.export_into(&mut p1).unwrap();
    q1.set_training(false);
    tch::no_grad(|| assert!(rel_error(&p1.forward(&x).unwrap(), &q1.forward(&x).unwrap()) <= 1e-5));
    let q2 = Q2Net::new(&small_q2(), Device::Cpu, ConvMode::Equivariant).unwrap();
    let mut p2 = Q2Net::new(&small_q2(), Device::Cpu, ConvMode::Plain).unwrap();
    q2.export_into(&mut p2).unwrap();
    tch::no_grad(|| assert!(rel_error(&p2.forward(&x).unwrap(), &q2.forward(&x).unwrap()) <= 1e-5));
}

#[test]
fn save_load_round_trip_and_bad_files() {
    let _rng = torch_rng();
    let dir = std::env::temp_dir().join(format!("symgrasp-nets-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("q2.safetensors");
    let x = Tensor::rand([2, 1, 32, 32], (Kind::Float, Device::Cpu));
    let q2 = Q2Net::new(&small_q2(), Device::Cpu, ConvMode::Equivariant).unwrap();
    q2.save(&path).unwrap();
    let mut other = Q2Net::new(&small_q2(), Device::Cpu, ConvMode::Equivariant).unwrap();
    tch::no_grad(|| assert!(rel_error(&other.forward(&x).unwrap(), &q2.forward(&x).unwrap()) > 1e-3));
    other.load(&path).unwrap();
    tch::no_grad(|| assert!(rel_error(&other.forward(&x).unwrap(), &q2.forward(&x).unwrap()) <= 1e-6));

    // a network with other field types refuses the file, naming the layer
    let mut wider = Q2Net::new(&Q2Config { fields: vec![2, 3, 3, 5], ..small_q2() }, Device::Cpu, ConvMode::Equivariant).unwrap();
    let e = wider.load(&path).unwrap_err().to_string();
    assert!(e.contains("network structure differs at layer"), "{e}");

    // a truncated file is refused and the network keeps its weights
    let bytes = std::fs::read(&path).unwrap();
    let trunc = dir.join("trunc.safetensors");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    let before = tch::no_grad(|| other.forward(&x).unwrap());
    let e = other.load(&trunc).unwrap_err().to_string();
    assert!(e.contains("trunc.safetensors") && e.contains("not a valid safetensors"), "{e}");
    tch::no_grad(|| assert!(rel_error(&other.forward(&x).unwrap(), &before) == 0.0));
    // garbage and a missing file
    std::fs::write(&trunc, b"not weights").unwrap();
    assert!(other.load(&trunc).is_err());
    assert!(other.load(&dir.join("absent.safetensors")).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_network_inputs_are_refused() {
    let _rng = torch_rng();
    let q1 = Q1Net::new(&small_q1(), Device::Cpu, ConvMode::Equivariant).unwrap();
    let e = q1.forward(&Tensor::zeros([1, 2, 32, 32], (Kind::Float, Device::Cpu))).unwrap_err();
    assert!(e.to_string().contains("(B, 1, H, W)"), "{e}");
    let e = q1.forward(&Tensor::zeros([1, 1, 30, 32], (Kind::Float, Device::Cpu))).unwrap_err();
    assert!(e.to_string().contains("divisible by 16"), "{e}");
    let nan = Tensor::full([1, 1, 32, 32], f64::NAN, (Kind::Float, Device::Cpu));
    assert!(q1.forward(&nan).unwrap_err().to_string().contains("NaN"));
    let q2 = Q2Net::new(&small_q2(), Device::Cpu, ConvMode::Equivariant).unwrap();
    let e = q2.forward(&Tensor::zeros([1, 1, 24, 24], (Kind::Float, Device::Cpu))).unwrap_err();
    assert!(e.to_string().contains("crop must be 32×32"), "{e}");
    assert!(Q1Net::new(&Q1Config { fields: vec![4], ..small_q1() }, Device::Cpu, ConvMode::Equivariant).is_err());
}

/// A weights file stores a fingerprint of the filters its coefficients gave when saved. A file
/// whose coefficients give other filters here (as with another build's kernel basis; emulated
/// by editing the stored fingerprint) is refused, naming the layer, and nothing is loaded.
#[test]
fn weights_whose_filters_differ_from_the_saved_ones_are_refused() {
    let _rng = torch_rng();
    let dir = std::env::temp_dir().join(format!("symgrasp-probe-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("q2.safetensors");
    let q2 = Q2Net::new(&small_q2(), Device::Cpu, ConvMode::Equivariant).unwrap();
    q2.save(&path).unwrap();

    // Rewrite the safetensors header (8-byte length + JSON) with the second layer's first
    // probe value negated.
    let bytes = std::fs::read(&path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let probes = header["__metadata__"]["filter_probes"].as_str().unwrap().to_string();
    let mut lines: Vec<String> = probes.lines().map(String::from).collect();
    assert_eq!(lines.len(), q2.convs().len());
    let mut vals: Vec<f64> = lines[1].split_whitespace().map(|v| v.parse().unwrap()).collect();
    vals[0] = -vals[0] + 1.0;
    lines[1] = vals.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(" ");
    header["__metadata__"]["filter_probes"] = serde_json::Value::String(lines.join("\n"));
    let h = serde_json::to_vec(&header).unwrap();
    let mut edited = (h.len() as u64).to_le_bytes().to_vec();
    edited.extend_from_slice(&h);
    edited.extend_from_slice(&bytes[8 + n..]);
    let bad = dir.join("other-basis.safetensors");
    std::fs::write(&bad, edited).unwrap();

    let x = Tensor::rand([2, 1, 32, 32], (Kind::Float, Device::Cpu));
    let mut other = Q2Net::new(&small_q2(), Device::Cpu, ConvMode::Equivariant).unwrap();
    let before = tch::no_grad(|| other.forward(&x).unwrap());
    let e = other.load(&bad).unwrap_err().to_string();
    let layer = q2.convs()[1].name().to_string();
    assert!(e.contains("computes other filters") && e.contains(&layer), "{e}");
    tch::no_grad(|| assert!(rel_error(&other.forward(&x).unwrap(), &before) == 0.0));
    // The unedited file loads.
    other.load(&path).unwrap();
    tch::no_grad(|| assert!(rel_error(&other.forward(&x).unwrap(), &q2.forward(&x).unwrap()) <= 1e-6));
    std::fs::remove_dir_all(&dir).ok();
}

/// `stage_activity` reports every ReLU'd stage in order; with zero biases (as initialised) an
/// empty input leaves every stage dead, and a structured one wakes some of each stage.
#[test]
fn q1_stage_activity_names_every_stage() {
    let _rng = torch_rng();
    tch::manual_seed(3);
    let q1 = Q1Net::new(&small_q1(), Device::Cpu, ConvMode::Equivariant).unwrap();
    let names = ["stem", "enc0", "enc1", "enc2", "enc3", "enc4", "dec4", "dec3", "dec2", "dec1", "head"];
    let zero = q1.stage_activity(&Tensor::zeros([1, 1, 32, 32], (Kind::Float, Device::Cpu))).unwrap();
    assert_eq!(zero.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), names);
    assert!(zero.iter().all(|(_, f)| *f == 0.0), "{zero:?}");
    let x = Tensor::randn([1, 1, 32, 32], (Kind::Float, Device::Cpu));
    let act = q1.stage_activity(&x).unwrap();
    assert!(act.iter().all(|(_, f)| (0.0..=1.0).contains(f)), "{act:?}");
    assert!(act[0].1 > 0.2 && act[0].1 < 0.8, "a zero-mean input should wake about half the stem: {act:?}");
}

/// With `precision = bf16` every convolution but the output layer computes in bf16: both
/// networks then track their f32 selves to bf16 rounding (percent level, not exactly), and
/// still obey their symmetry to that level; back in f32 they are exactly as before.
#[test]
fn bf16_networks_track_f32_and_keep_f32_heads() {
    let _rng = torch_rng();
    use equi::Precision;
    // The `fast` widths: the narrow test nets can start with dead stages, whose constant
    // output rounds to itself.
    let fast = learner::LearnerConfig::fast();
    tch::manual_seed(2);
    let mut q1 = Q1Net::new(&fast.q1, Device::Cpu, ConvMode::Equivariant).unwrap();
    let mut q2 = Q2Net::new(&fast.q2, Device::Cpu, ConvMode::Equivariant).unwrap();
    let x1 = Tensor::rand([2, 1, 32, 32], (Kind::Float, Device::Cpu)) - 0.5;
    let x2 = Tensor::rand([3, 1, 32, 32], (Kind::Float, Device::Cpu));
    let (want1, want2) = tch::no_grad(|| (q1.forward_logits(&x1).unwrap(), q2.forward_logits(&x2).unwrap()));
    q1.set_precision(Precision::Bf16);
    q2.set_precision(Precision::Bf16);
    for convs in [q1.convs(), q2.convs()] {
        let (last, rest) = convs.split_last().unwrap();
        assert_eq!(last.precision(), Precision::F32, "the output layer must stay f32");
        assert!(rest.iter().all(|c| c.precision() == Precision::Bf16));
    }
    let (got1, got2) = tch::no_grad(|| (q1.forward_logits(&x1).unwrap(), q2.forward_logits(&x2).unwrap()));
    assert_eq!(got1.kind(), Kind::Float);
    let mut rounding = 0.0f64;
    for (name, got, want) in [("q1", &got1, &want1), ("q2", &got2, &want2)] {
        let err = rel_error(got, want);
        assert!(err > 0.0 && err < 0.1, "{name} bf16 against f32: {err:e}");
        rounding = rounding.max(err);
    }
    // The symmetry breaks only by rounding: a rotated input rounds to the rotated values and
    // only the order of the sums differs, but an output near a rounding boundary can round
    // either way and the difference grows through the layers. How far it grows depends on
    // the CPU's bf16 kernels: up to 2.5× the bf16-against-f32 error (8 % of the largest
    // logit) with AMX tiles and with the AVX2 emulation, 6.9× (0.104 against 0.015) with
    // AVX-512 BF16 on an AMD Zen 4. So the bound is on the error itself, against 1e-5 in f32
    // (`q1_is_d4_equivariant_end_to_end`); above that, so that bf16 really is on.
    let d4 = Group::dihedral(4).unwrap();
    let t = FieldType::trivial(&d4, 1).unwrap();
    let sym = tch::no_grad(|| exact_equivariance_error(&t, &t, &x1, &|x| q1.forward(x)).unwrap());
    assert!(sym > 1e-4 && sym < 0.2, "bf16 q1 symmetry error {sym:e} (its rounding against f32: {rounding:e})");
    q1.set_precision(Precision::F32);
    q2.set_precision(Precision::F32);
    let (back1, back2) = tch::no_grad(|| (q1.forward_logits(&x1).unwrap(), q2.forward_logits(&x2).unwrap()));
    assert_eq!(rel_error(&back1, &want1), 0.0);
    assert_eq!(rel_error(&back2, &want2), 0.0);
}

/// Configs written before the key existed compute in f32.
#[test]
fn precision_defaults_to_f32_for_old_configs() {
    let _rng = torch_rng();
    let mut v = toml::Value::try_from(learner::LearnerConfig::fast()).unwrap();
    v.as_table_mut().unwrap().remove("precision");
    let old: learner::LearnerConfig = v.try_into().unwrap();
    assert_eq!(old.precision, equi::Precision::F32);
    let bad = learner::LearnerConfig::fast().with_overrides("precision = \"fp8\"\n");
    assert!(bad.is_err_and(|e| e.to_string().contains("fp8")));
}

/// Every preset is found by name and valid for the simulator's 128-px view; `lite` is `fast`
/// with narrower networks (a third of `fast`'s parameters or fewer) and nothing else
/// changed but Adam's rate and the L1'' pixel count (and `fast`'s f32 hand-over of it); an unknown name is refused with the names there are.
#[test]
fn presets_by_name() {
    let _rng = torch_rng();
    use learner::LearnerConfig;
    for name in ["fast", "lite", "paper"] {
        let c = LearnerConfig::preset(name).unwrap();
        assert_eq!(c.preset, name);
        c.validate(128).unwrap();
    }
    let (fast, lite) = (LearnerConfig::fast(), LearnerConfig::lite());
    let params = |c: &LearnerConfig| {
        let q1 = Q1Net::new(&c.q1, Device::Cpu, ConvMode::Equivariant).unwrap();
        let q2 = Q2Net::new(&c.q2, Device::Cpu, ConvMode::Equivariant).unwrap();
        (q1.num_params(), q2.num_params())
    };
    let ((f1, f2), (l1, l2)) = (params(&fast), params(&lite));
    assert!(3 * l1 <= f1 && 3 * l2 <= f2, "lite {l1} / {l2} against fast {f1} / {f2}");
    // `lite` draws fewer L1'' pixels, for time (stop 42).
    assert!(lite.agent.boltzmann_pixels < fast.agent.boltzmann_pixels);
    // Everything else is `fast`'s: with lite's widths, kernel, rate and L1'' pixels put back it is `fast`.
    let mut back = lite.clone();
    (back.preset, back.q1.fields, back.q2.fields, back.q2.block_kernel, back.agent.lr) = (fast.preset.clone(), fast.q1.fields.clone(), fast.q2.fields.clone(), fast.q2.block_kernel, fast.agent.lr);
    back.agent.boltzmann_pixels = fast.agent.boltzmann_pixels;
    back.agent.boltzmann_pixels_schedule = fast.agent.boltzmann_pixels_schedule.clone();
    assert_eq!(back, fast);
    let err = LearnerConfig::preset("tiny").unwrap_err().to_string();
    assert!(err.contains("tiny") && err.contains("lite") && err.contains("paper"), "{err}");
}
