//! The agent: loss targets, crops, augmentation consistency, selection, and the equivariance
//! of the whole q1/q2 pipeline.

use learner::augment::{sample_augment, Augment};
use learner::config::{AgentConfig, Ensemble, FailureTarget, LearnerConfig};
use learner::replay::{Grasp, NewestSlots, Outcome, ReplayBuffer, Sample};
use learner::{Agent, EquiNet, Q1Config, Q2Config};
use rand::SeedableRng;
use sim::{Grid, SimConfig};
use tch::{Device, Kind, Reduction, Tensor};

mod common;

/// libtorch's generator is global and the tests of this file run in parallel threads: every
/// agent is built here, seeded, under one lock, so that another test's draws cannot fall
/// between the seed and the weights (two `tiny` agents must be identical).
fn seeded_agent(seed: i64, cfg: &LearnerConfig, side: usize, border: usize) -> learner::Result<Agent> {
    let _guard = common::torch_rng();
    tch::manual_seed(seed);
    Agent::new(cfg, side, border, Device::Cpu)
}

/// A small agent over `side`×`side` heightmaps, so that exact checks stay cheap.
fn tiny(side: usize, border: usize, k: usize) -> Agent {
    tiny_with_heads(side, border, k, 0.05)
}

/// `tiny` with its output layers drawn at `head_scale` of their full size.
fn tiny_with_heads(side: usize, border: usize, k: usize, head_scale: f64) -> Agent {
    let mut cfg = LearnerConfig::fast();
    cfg.q1 = Q1Config { rotations: 4, flip: true, fields: vec![1, 2], kernel: 3, head_channels: 0 };
    cfg.q1_downsample = 1;
    cfg.q2 = Q2Config { rotations: 16, fields: vec![1, 1], first_kernel: 5, block_kernel: 3, crop: 16, primitives: 1, aux_outputs: 0 };
    // The paper's agent settings (Huber, L1'' over the whole region), which the hand-made
    // checks below spell out; the fast preset's learning rate.
    cfg.agent = AgentConfig { lr: cfg.agent.lr, boltzmann_pixels: k, ..AgentConfig::default() };
    // Small random output layers: the fast preset zeroes them, which would make every Q exactly
    // 0.5; full-size ones saturate the sigmoids.
    cfg.head_init_scale = head_scale;
    seeded_agent(3, &cfg, side, border).unwrap()
}

fn random_map(side: usize, seed: u64) -> Vec<f32> {
    use rand::Rng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    // Smooth blobs so that crops have structure.
    let blobs: Vec<(f32, f32, f32)> = (0..6).map(|_| (rng.random_range(0.0..side as f32), rng.random_range(0.0..side as f32), rng.random_range(0.01..0.05))).collect();
    (0..side * side)
        .map(|i| {
            let (r, c) = ((i / side) as f32, (i % side) as f32);
            blobs.iter().map(|(br, bc, h)| h * (-((r - br).powi(2) + (c - bc).powi(2)) / 20.0).exp()).sum()
        })
        .collect()
}

/// A smooth elongated bump along direction φ through the point (centre, centre) of a
/// `side`×`side` map (Gaussian, σ 6 px along, 2 px across): smooth, so that its turns are well
/// represented on the pixel grid.
fn bar(phi: f32, side: usize, centre: f32) -> Vec<f32> {
    let (dr, dc) = (phi.cos(), phi.sin());
    (0..side * side)
        .map(|i| {
            let (r, c) = ((i / side) as f32 - centre, (i % side) as f32 - centre);
            let along = r * dr + c * dc;
            let across = -r * dc + c * dr;
            0.04 * (-(along * along) / 72.0 - (across * across) / 8.0).exp()
        })
        .collect()
}

fn huber(a: f64, b: f64) -> f64 {
    let d = (a - b).abs();
    if d < 1.0 { 0.5 * d * d } else { d - 0.5 }
}

fn values(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(&t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
}

/// L1' and L2 recomputed by hand from the networks' outputs with the per-term loss `f(q, target)`:
/// successes pull q1 to r, failures to the best *other* angle of q2 (clamped), each outcome
/// averaged on its own, then summed. Returns (L1', L2, the successes' terms).
fn hand_losses(agent: &Agent, batch: &[Sample], side: usize, f: impl Fn(f64, f64) -> f64) -> (f64, f64, Vec<f64>) {
    hand_losses_over(agent, batch, side, f, true)
}

/// `hand_losses`, with the failure target over the other angles (`other_angles`, the paper)
/// or over every angle (what a port that missed the correction would compute).
fn hand_losses_over(agent: &Agent, batch: &[Sample], side: usize, f: impl Fn(f64, f64) -> f64, other_angles: bool) -> (f64, f64, Vec<f64>) {
    let (mut l2, mut succ, mut fail) = (0.0, vec![], vec![]);
    for s in batch {
        let hm = agent.heightmaps(&[s.heightmap.as_slice()]);
        let q1 = values(&agent.q1_map(&hm).unwrap())[s.row * side + s.col];
        let q2 = values(&agent.q2_values(&agent.crops(&hm, &[(0, s.row, s.col)])).unwrap());
        l2 += f(q2[s.angle], s.reward as f64) / batch.len() as f64;
        if s.reward > 0.0 {
            succ.push(f(q1, 1.0));
        } else {
            let other = q2.iter().enumerate().filter(|(j, _)| !other_angles || *j != s.angle).map(|(_, v)| *v).fold(0.0, f64::max).clamp(0.0, 1.0);
            fail.push(f(q1, other));
        }
    }
    (mean(&succ) + mean(&fail), l2, succ)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// A batch of four grasps, two successes and two failures, at different pixels and angles.
fn four_grasps(side: usize) -> Vec<Sample> {
    (0..4)
        .map(|i| Sample { heightmap: random_map(side, i), row: 10 + i as usize * 3, col: 20 - i as usize * 2, angle: (i as usize * 3) % 8, reward: if i % 2 == 0 { 1.0 } else { 0.0 }, outcome: None })
        .collect()
}

/// Puts each failure of `batch` at q2's best angle at its pixel, so that L1''s failure target
/// (the best *other* angle) differs from q2's maximum over all angles: with a random angle it
/// would differ only by chance, and a target taken over every angle would pass unseen.
fn failures_at_q2s_best_angle(agent: &Agent, batch: &mut [Sample]) {
    for s in batch.iter_mut().filter(|s| s.reward <= 0.0) {
        let hm = agent.heightmaps(&[s.heightmap.as_slice()]);
        let q2 = values(&agent.q2_values(&agent.crops(&hm, &[(0, s.row, s.col)])).unwrap());
        s.angle = (0..q2.len()).max_by(|&a, &b| q2[a].total_cmp(&q2[b])).unwrap();
    }
}

/// That L1' computed with the failure target over every angle differs from the paper's
/// `l1` by far more than the checks' tolerance: else matching `l1` would not tell them apart.
fn assert_target_correction_shows(agent: &Agent, batch: &[Sample], side: usize, f: impl Fn(f64, f64) -> f64, l1: f64) {
    let (naive, _, _) = hand_losses_over(agent, batch, side, f, false);
    assert!((naive - l1).abs() > 1e-4, "L1' over every angle {naive} vs over the other angles {l1}: the check would be empty");
}

/// L2 and L1' match the hand computation with Huber terms.
#[test]
fn loss_terms_match_hand_computation() {
    let side = 32;
    // Output layers at half size, so that q2's angles differ by more than rounding.
    let agent = tiny_with_heads(side, 8, 0, 0.5);
    let mut batch = four_grasps(side);
    failures_at_q2s_best_angle(&agent, &mut batch);
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let (_, terms) = agent.loss(&batch, &mut rng).unwrap();
    let (l1, l2, succ) = hand_losses(&agent, &batch, side, huber);
    assert_target_correction_shows(&agent, &batch, side, huber, l1);
    assert!((terms.l2 - l2).abs() < 1e-6, "L2 {} vs {}", terms.l2, l2);
    assert!((terms.l1 - l1).abs() < 1e-6, "L1' {} vs {}", terms.l1, l1);
    assert_eq!(terms.l1_boltzmann, 0.0);
    assert!((terms.total - (l1 + l2)).abs() < 1e-6);

    // The "reward" ablation: failures regress q1 towards 0.
    let mut cfg = agent.cfg.clone();
    cfg.agent.failure_target = FailureTarget::Reward;
    let mut a2 = tiny_with_heads(side, 8, 0, 0.5);
    a2.cfg = cfg;
    let (_, t2) = a2.loss(&batch, &mut rng).unwrap();
    let fail0: Vec<f64> = batch
        .iter()
        .filter(|s| s.reward == 0.0)
        .map(|s| {
            let hm = a2.heightmaps(&[s.heightmap.as_slice()]);
            huber(values(&a2.q1_map(&hm).unwrap())[s.row * side + s.col], 0.0)
        })
        .collect();
    assert!((t2.l1 - (mean(&succ) + mean(&fail0))).abs() < 1e-6);
}

/// `agent.l1_neighbours`: L1' gains, at weight w, the same targets at the 8 q1 cells around
/// each grasp's (offsets of `q1_downsample` heightmap pixels, so each is a different cell of
/// q1's half-resolution map), those outside the action region left out, each outcome averaged
/// on its own as in L1'.
#[test]
fn l1_neighbours_add_the_grasps_targets_at_the_surrounding_q1_cells() {
    let (side, border) = (32, 8);
    let mut agent = tiny(side, border, 0);
    let mut cfg = agent.cfg.clone();
    cfg.q1_downsample = 2;
    agent.cfg = cfg.clone();
    let mut batch = four_grasps(side);
    // At the region's first row and last column: only 3 of its neighbours are inside.
    batch.push(Sample { heightmap: random_map(side, 9), row: border, col: side - border - 1, angle: 2, reward: 1.0, outcome: None });
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let (l1_own, _, _) = hand_losses(&agent, &batch, side, huber);
    assert!((agent.loss(&batch, &mut rng).unwrap().1.l1 - l1_own).abs() < 1e-6, "off: L1' alone");
    let w = 0.5;
    cfg.agent.l1_neighbours = w;
    agent.cfg = cfg.clone();
    let (mut succ, mut fail, mut kept) = (vec![], vec![], 0);
    for s in &batch {
        let hm = agent.heightmaps(&[s.heightmap.as_slice()]);
        let q1 = values(&agent.q1_map(&hm).unwrap());
        let q2 = values(&agent.q2_values(&agent.crops(&hm, &[(0, s.row, s.col)])).unwrap());
        let target = if s.reward > 0.0 { 1.0 } else { q2.iter().enumerate().filter(|(j, _)| *j != s.angle).map(|(_, v)| *v).fold(0.0, f64::max).clamp(0.0, 1.0) };
        for dr in [-2i64, 0, 2] {
            for dc in [-2i64, 0, 2] {
                let (r, c) = (s.row as i64 + dr, s.col as i64 + dc);
                let inside = |x: i64| x >= border as i64 && x < (side - border) as i64;
                if (dr, dc) == (0, 0) || !inside(r) || !inside(c) {
                    continue;
                }
                // Two heightmap pixels apart at downsample 2: never the grasp's own q1 cell.
                assert_ne!((r / 2, c / 2), (s.row as i64 / 2, s.col as i64 / 2));
                kept += 1;
                let v = huber(q1[r as usize * side + c as usize], target);
                if s.reward > 0.0 { succ.push(v) } else { fail.push(v) }
            }
        }
    }
    assert_eq!(kept, 4 * 8 + 3, "the edge grasp keeps 3 neighbours");
    let with = agent.loss(&batch, &mut rng).unwrap().1;
    let want = l1_own + w * (mean(&succ) + mean(&fail));
    assert!((with.l1 - want).abs() < 1e-6, "L1' with neighbours {} vs {}", with.l1, want);
    assert!(with.l1 > l1_own + 1e-3, "the neighbours add to the loss");
    // Out of range or not a number: refused by name.
    for bad in [-0.1, 9.0, f64::NAN] {
        let mut c = LearnerConfig::fast();
        c.agent.l1_neighbours = bad;
        let e = c.validate(128).unwrap_err().to_string();
        assert!(e.contains("agent.l1_neighbours"), "{e}");
    }
}

/// The cross-entropy loss: L2 and L1' are binary cross-entropies of the same Q values and
/// targets, and on a saturated Q its gradient stays finite where Huber's vanishes.
#[test]
fn cross_entropy_loss_matches_hand_computation_and_survives_saturation() {
    use learner::config::LossKind;
    let side = 32;
    let mut agent = tiny_with_heads(side, 8, 0, 0.5);
    agent.cfg.agent.loss = LossKind::CrossEntropy;
    let mut batch = four_grasps(side);
    failures_at_q2s_best_angle(&agent, &mut batch);
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let (_, terms) = agent.loss(&batch, &mut rng).unwrap();
    let bce = |q: f64, t: f64| -(t * q.ln() + (1.0 - t) * (1.0 - q).ln());
    let (l1, l2, _) = hand_losses(&agent, &batch, side, bce);
    assert_target_correction_shows(&agent, &batch, side, bce, l1);
    assert!((terms.l2 - l2).abs() < 1e-5, "L2 {} vs {}", terms.l2, l2);
    assert!((terms.l1 - l1).abs() < 1e-5, "L1' {} vs {}", terms.l1, l1);

    // A logit of −30 (Q ≈ 1e-13) against a target of 1: Huber's gradient on the logit is
    // ~1e-13, cross-entropy's is Q − 1 ≈ −1.
    let logit = Tensor::from_slice(&[-30.0f32]).set_requires_grad(true);
    let one = Tensor::from_slice(&[1.0f32]);
    logit.binary_cross_entropy_with_logits::<Tensor>(&one, None, None, Reduction::Mean).backward();
    let g_ce = logit.grad().double_value(&[0]);
    let logit2 = Tensor::from_slice(&[-30.0f32]).set_requires_grad(true);
    logit2.sigmoid().smooth_l1_loss(&one, Reduction::Mean, 1.0).backward();
    let g_huber = logit2.grad().double_value(&[0]);
    assert!((g_ce + 1.0).abs() < 1e-6 && g_huber.abs() < 1e-9, "gradients: cross-entropy {g_ce}, Huber {g_huber}");
}

/// L1'' with k = every pixel of the action region: the draw without replacement takes them
/// all, so the term is the mean Huber loss between q1 and max_θ q2 over the whole region.
#[test]
fn boltzmann_term_over_the_whole_region() {
    let (side, border) = (16, 4);
    let region = (side - 2 * border) * (side - 2 * border);
    let agent = tiny(side, border, region);
    let s = Sample { heightmap: random_map(side, 9), row: 8, col: 8, angle: 2, reward: 0.0, outcome: None };
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let (_, terms) = agent.loss(std::slice::from_ref(&s), &mut rng).unwrap();
    let hm = agent.heightmaps(&[s.heightmap.as_slice()]);
    let q1 = values(&agent.q1_map(&hm).unwrap());
    let mut total = 0.0;
    for r in border..side - border {
        for c in border..side - border {
            let q2 = values(&agent.q2_values(&agent.crops(&hm, &[(0, r, c)])).unwrap());
            let target = q2.iter().copied().fold(f64::NEG_INFINITY, f64::max).clamp(0.0, 1.0);
            total += huber(q1[r * side + c].clamp(0.0, 1.0), target);
        }
    }
    let expect = total / region as f64;
    assert!((terms.l1_boltzmann - expect).abs() < 1e-6, "{} vs {}", terms.l1_boltzmann, expect);
}

/// L1'' over the action mask (`boltzmann_region = "mask"`) with k = the mask's pixel count:
/// the draw without replacement takes exactly the mask's pixels, never the rest of the
/// region, so the term is the mean Huber loss between q1 and max_θ q2 over the mask, which is
/// built here by hand from the height above the threshold and the dilation disk.
#[test]
fn boltzmann_term_over_the_mask() {
    let (side, border, peak) = (16usize, 4usize, (8usize, 9usize));
    let mut map = vec![0.0f32; side * side];
    map[peak.0 * side + peak.1] = 0.03;
    let d = SimConfig::default().episode.mask_dilation as i64;
    let inside = |x: usize| (border..side - border).contains(&x);
    let mask: Vec<(usize, usize)> = (0..side)
        .flat_map(|r| (0..side).map(move |c| (r, c)))
        .filter(|&(r, c)| inside(r) && inside(c))
        .filter(|&(r, c)| (r as i64 - peak.0 as i64).pow(2) + (c as i64 - peak.1 as i64).pow(2) <= d * d)
        .collect();
    let region = (side - 2 * border).pow(2);
    assert!(mask.len() > 8 && mask.len() < region, "the mask ({}) is part of the region ({region})", mask.len());
    let mut agent = tiny(side, border, mask.len());
    assert_eq!(agent.mask.mask_dilation as i64, d);
    agent.cfg.agent.boltzmann_region = learner::config::BoltzmannRegion::Mask;
    let s = Sample { heightmap: map.clone(), row: 8, col: 8, angle: 2, reward: 0.0, outcome: None };
    let hm = agent.heightmaps(&[s.heightmap.as_slice()]);
    let q1 = values(&agent.q1_map(&hm).unwrap());
    let term_over = |pixels: &[(usize, usize)]| {
        pixels
            .iter()
            .map(|&(r, c)| {
                let q2 = values(&agent.q2_values(&agent.crops(&hm, &[(0, r, c)])).unwrap());
                huber(q1[r * side + c].clamp(0.0, 1.0), q2.iter().copied().fold(f64::NEG_INFINITY, f64::max).clamp(0.0, 1.0))
            })
            .sum::<f64>()
            / pixels.len() as f64
    };
    let expect = term_over(&mask);
    let all: Vec<(usize, usize)> = (border..side - border).flat_map(|r| (border..side - border).map(move |c| (r, c))).collect();
    assert!((expect - term_over(&all)).abs() > 1e-6, "the mask's term equals the region's: the check would be empty");
    for seed in 0..3 {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (_, terms) = agent.loss(std::slice::from_ref(&s), &mut rng).unwrap();
        assert!((terms.l1_boltzmann - expect).abs() < 1e-6, "draw {seed}: {} vs {expect}", terms.l1_boltzmann);
    }
}

/// The crop check (`agent.crop_check`, on in the paper and the presets): a pixel whose crop has
/// nothing in its centre is redrawn (up to 10 times). At a temperature high enough that q1
/// hardly matters, a mask of one pixel on an object and one on bare floor gives the floor pixel
/// about half the choices without the check and almost none with it (all 11 draws must land
/// on it: 2^-11).
#[test]
fn crop_check_redraws_pixels_with_nothing_in_their_crop() {
    let side = 32;
    let (object, floor) = ((10usize, 10usize), (21usize, 21usize));
    let map: Vec<f32> = (0..side * side)
        .map(|i| {
            let (r, c) = ((i / side) as f32 - object.0 as f32, (i % side) as f32 - object.1 as f32);
            if r * r + c * c <= 9.0 { 0.03 } else { 0.0 }
        })
        .collect();
    let mut mask = Grid::filled(side, side, false);
    mask[object] = true;
    mask[floor] = true;
    let floor_share = |check: bool| {
        let mut agent = tiny(side, 8, 0);
        agent.cfg.agent.crop_check = check;
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let picks: Vec<(usize, usize)> = (0..200).map(|_| agent.select(&map, &mask, 100.0, false, &mut rng).map(|c| (c.row, c.col)).unwrap()).collect();
        assert!(picks.iter().all(|p| *p == object || *p == floor), "choices stay on the mask");
        picks.iter().filter(|p| **p == floor).count()
    };
    let off = floor_share(false);
    assert!((60..=140).contains(&off), "without the check the floor pixel takes about half the choices, took {off} of 200");
    let on = floor_share(true);
    assert!(on <= 2, "with the check the floor pixel is redrawn, yet took {on} of 200");
}

/// A batch the losses cannot use is refused by name before any tensor is built (tch would
/// panic on a wrong size or an index off the image), and a refused SGD step
/// leaves both networks and optimisers untouched (NaN heights would poison the weights).
#[test]
fn bad_batches_are_refused_by_name_and_change_nothing() {
    let side = 32;
    let mut agent = tiny(side, 8, 2);
    let good = four_grasps(side);
    let before = common::agent_state(&agent);
    let cases: Vec<(&str, Box<dyn Fn(&mut Sample)>)> = vec![
        ("heights, not 32×32", Box::new(|s| s.heightmap.truncate(100))),
        ("NaN", Box::new(|s| s.heightmap[5] = f32::NAN)),
        ("outside the 32×32 image", Box::new(|s| s.row = 32)),
        ("outside the 32×32 image", Box::new(|s| s.angle = 8)),
        ("reward", Box::new(|s| s.reward = 2.0)),
    ];
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    for (want, spoil) in &cases {
        let mut batch = good.clone();
        spoil(&mut batch[2]);
        let e = agent.sgd_step(&batch, &mut rng).unwrap_err().to_string();
        assert!(e.contains("batch sample 2") && e.contains(want), "{want}: {e}");
        assert!(agent.q2_loss(&batch).unwrap_err().to_string().contains(want));
    }
    assert!(agent.sgd_step(&[], &mut rng).unwrap_err().to_string().contains("empty batch"));
    assert!(common::agent_state(&agent) == before, "a refused step changed the agent");
    agent.sgd_step(&good, &mut rng).unwrap();
    assert!(common::agent_state(&agent) != before, "the good batch trains");
}

#[test]
fn crops_replicate_edges_and_subtract_the_reference_height() {
    let side = 32;
    let mut agent = tiny(side, 8, 0);
    let map = random_map(side, 4);
    let hm = agent.heightmaps(&[map.as_slice()]);
    agent.cfg.agent.q2_input = learner::config::Q2Input::Raw;
    let crop = values(&agent.crops(&hm, &[(0, 2, 30)]));
    let c = 16usize;
    for i in 0..c {
        for j in 0..c {
            // The grasp pixel is at crop index (8, 8); outside the map the edge repeats.
            let r = (2 + i).saturating_sub(8).min(side - 1);
            let col = (30 + j).saturating_sub(8).min(side - 1);
            assert_eq!(crop[i * c + j] as f32, map[r * side + col], "crop ({i},{j})");
        }
    }
    agent.cfg.agent.q2_input = learner::config::Q2Input::MinusZ;
    let shifted = values(&agent.crops(&hm, &[(0, 16, 16)]));
    let raw: Vec<f32> = (0..c * c).map(|k| map[(8 + k / c) * side + 8 + k % c]).collect();
    let centre: Vec<f32> = (4..12).flat_map(|i| (4..12).map(move |j| (i, j))).map(|(i, j)| raw[i * c + j]).collect();
    let (mx, mn) = (centre.iter().copied().fold(f32::MIN, f32::max), centre.iter().copied().fold(f32::MAX, f32::min));
    let z = (mx - 0.04).max(mn + 0.01).max(0.01);
    for k in 0..c * c {
        assert!((shifted[k] as f32 - (raw[k] - z)).abs() < 1e-6);
    }
}

/// A 128×128 map with one elongated ridge along `RIDGE_ANGLE` (row, col coordinates), its
/// height rising along it so that every point of it is told apart; and a grasp on it.
const RIDGE_ANGLE: f32 = 0.5;
const RIDGE_GRASP: (usize, usize, usize) = (62, 67, 3);
fn ridge_map(n: usize) -> Vec<f32> {
    let (ca, sa) = (RIDGE_ANGLE.cos(), RIDGE_ANGLE.sin());
    (0..n * n)
        .map(|i| {
            let (r, c) = ((i / n) as f32 - 60.0, (i % n) as f32 - 66.0);
            let along = r * ca + c * sa;
            let across = -r * sa + c * ca;
            if along.abs() < 18.0 && across.abs() < 5.0 { 0.03 + 0.0005 * along } else { 0.0 }
        })
        .collect()
}

/// That the augmented image `out` with the grasp (row, col, angle) shows the ridge grasp of
/// `ridge_map` at the same object point (same height) at the same angle to the ridge's axis
/// (a mirror, `flip`, reverses angles, so the relative angle changes sign with it).
fn assert_same_ridge_grasp(n: usize, out: &[f32], (row, col, angle): (usize, usize, usize), flip: bool, what: &str) {
    let map = ridge_map(n);
    let (r0, c0, a0) = RIDGE_GRASP;
    assert!((16..112).contains(&row) && (16..112).contains(&col), "{what} left the action region");
    assert!((out[row * n + col] - map[r0 * n + c0]).abs() < 0.0015, "{what}: height moved");
    // Ridge direction in the augmented image by PCA of its pixels.
    let px: Vec<(f32, f32)> = (0..n * n).filter(|&i| out[i] > 0.0).map(|i| ((i / n) as f32, (i % n) as f32)).collect();
    let (_, _, axis) = sim::grid::principal_axis(&px);
    let pi = std::f32::consts::PI;
    let rel = |theta: f32, axis: f32| (theta - axis).rem_euclid(pi);
    let before = rel(a0 as f32 * pi / 8.0, RIDGE_ANGLE);
    let before = if flip { (pi - before).rem_euclid(pi) } else { before };
    let after = rel(angle as f32 * pi / 8.0, axis);
    let d = (before - after).abs().min(pi - (before - after).abs());
    assert!(d < 0.08, "{what}: grasp-to-ridge angle {before} became {after}");
}

/// An augmented grasp lands on the same object point at the matching angle: with a known
/// elongated ridge, the mapped pixel keeps its height and the mapped angle keeps its angle to
/// the ridge's axis.
#[test]
fn augmentation_moves_image_and_action_together() {
    let n = 128;
    let map = ridge_map(n);
    let (row, col, angle) = RIDGE_GRASP;
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for _ in 0..40 {
        let a = sample_augment(&mut rng, n, 16, row, col, 4.8, true, true);
        let out = a.apply(&map, n);
        let (r2, c2) = a.map_point(n, row as f32, col as f32);
        assert_same_ridge_grasp(n, &out, (r2.round() as usize, c2.round() as usize, a.map_angle(angle, 8)), a.flip, &format!("{a:?}"));
    }
    // A quarter turn without shift is exactly torch's rot90 (row→col) and shifts angles by 4.
    let a = Augment { rot16: 4, t_row: 0.0, t_col: 0.0, flip: false };
    let t = Tensor::from_slice(&map).view([n as i64, n as i64]);
    let rot = Vec::<f32>::try_from(&t.rot90(1, [0, 1]).flatten(0, -1)).unwrap();
    assert_eq!(a.apply(&map, n), rot);
    assert_eq!(a.map_angle(3, 8), 7);
    assert_eq!(Augment { rot16: 0, t_row: 0.0, t_col: 0.0, flip: true }.map_angle(3, 8), 5);
}

/// The buffer's samples, as training draws them, carry the augmented image with the action
/// moved with it: every sampled grasp lands on the same ridge point at the same angle to the
/// ridge. Mirrored and plain copies are pushed as two grasps told apart by their reward, so
/// that each sample's check knows whether it was mirrored.
#[test]
fn replay_samples_move_the_action_with_the_image() {
    let n = 128;
    let (row, col, angle) = RIDGE_GRASP;
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let augs: Vec<Augment> = (0..48).map(|_| sample_augment(&mut rng, n, 16, row, col, 4.8, true, true)).collect();
    let (mirrored, plain): (Vec<Augment>, Vec<Augment>) = augs.iter().partition(|a| a.flip);
    assert!(mirrored.len() >= 8 && plain.len() >= 8, "both kinds drawn");
    assert!(plain.iter().any(|a| a.rot16 % 4 != 0), "turns other than quarter turns drawn");
    let mut buf = ReplayBuffer::new(1000);
    let grasp = |reward: f32| Grasp { heightmap: ridge_map(n), side: n, row, col, angle, reward, outcome: None };
    buf.push(grasp(1.0), &plain);
    buf.push(grasp(0.0), &mirrored);
    let mut moved = 0;
    for s in (0..6).flat_map(|_| buf.sample(&mut rng, 8, NewestSlots::NONE, 8)) {
        let flip = s.reward == 0.0;
        assert_same_ridge_grasp(n, &s.heightmap, (s.row, s.col, s.angle), flip, &format!("sample at ({}, {}, {}), mirrored {flip}", s.row, s.col, s.angle));
        moved += ((s.row, s.col, s.angle) != (row, col, angle)) as usize;
    }
    assert!(moved > 40, "the samples' actions moved ({moved} of 48)");
}

/// With `always` slots the newest grasp's copies end every batch, after a success as after a
/// failure; off, the newest grasp is drawn at its share.
#[test]
fn replay_newest_in_batch_takes_the_newest_grasp_whatever_its_outcome() {
    let side = 16;
    let centre = side * side / 2 + side / 2;
    let mut buf = ReplayBuffer::new(100);
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let augs: Vec<Augment> = (0..8).map(|k| Augment { rot16: k as u8 * 2, t_row: 0.0, t_col: 0.0, flip: false }).collect();
    let push = |buf: &mut ReplayBuffer, g: usize, reward: f32| {
        buf.push(Grasp { heightmap: vec![g as f32; side * side], side, row: 8, col: 8, angle: 1, reward, outcome: None }, &augs);
    };
    for g in 0..6 {
        push(&mut buf, g, (g % 2) as f32);
    }
    push(&mut buf, 6, 1.0);
    let heights = |b: &[Sample]| b.iter().map(|s| s.heightmap[centre]).collect::<Vec<_>>();
    let pf4 = NewestSlots { after_failure: 4, always: 0 };
    // After a success failure prioritising leaves every slot to the uniform draw ...
    let uniform: Vec<Sample> = (0..32).flat_map(|_| buf.sample(&mut rng, 8, pf4, 8)).collect();
    assert!(heights(&uniform).iter().filter(|&&h| h == 6.0).count() < 64, "after a success prioritising alone is uniform");
    // ... while `always` slots take the newest grasp's copies after a success ...
    for _ in 0..16 {
        let b = buf.sample(&mut rng, 8, NewestSlots { after_failure: 4, always: 2 }, 8);
        assert_eq!(heights(&b[6..]), vec![6.0, 6.0], "the last 2 slots hold the newest success");
        assert!(b[6..].iter().all(|s| s.reward == 1.0));
    }
    // ... and after a failure the larger of the two counts applies.
    push(&mut buf, 7, 0.0);
    for (slots, k) in [(NewestSlots { after_failure: 2, always: 3 }, 3), (NewestSlots { after_failure: 5, always: 1 }, 5)] {
        let b = buf.sample(&mut rng, 8, slots, 8);
        assert_eq!(heights(&b[8 - k..]), vec![7.0; k], "{slots:?}: the last {k} slots hold the newest failure");
    }
    // Off, nothing is forced: over many batches the newest grasp is drawn at its share.
    let off: Vec<Sample> = (0..64).flat_map(|_| buf.sample(&mut rng, 8, NewestSlots::NONE, 8)).collect();
    let share = heights(&off).iter().filter(|&&h| h == 7.0).count() as f64 / off.len() as f64;
    assert!(share < 0.3, "uniform draws give the newest of 8 grasps ~1/8 of the slots, got {share}");
    // The switch is checked against the batch.
    let mut cfg = LearnerConfig::lite();
    cfg.agent.newest_in_batch = cfg.agent.batch + 1;
    let err = cfg.validate(128).unwrap_err().to_string();
    assert!(err.contains("newest_in_batch"), "{err}");
    cfg.agent.newest_in_batch = cfg.agent.batch;
    cfg.validate(128).unwrap();
}

/// The buffer keeps each grasp once with its augmentations, FIFO, and puts the newest entries
/// into the batch after a failure.
#[test]
fn replay_prioritises_the_newest_failure() {
    let side = 16;
    let mut buf = ReplayBuffer::new(20);
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    for g in 0..5 {
        let augs: Vec<Augment> = (0..8).map(|k| Augment { rot16: k as u8 * 2, t_row: 0.0, t_col: 0.0, flip: false }).collect();
        buf.push(Grasp { heightmap: vec![g as f32; side * side], side, row: 8, col: 8, angle: 1, reward: if g == 4 { 0.0 } else { 1.0 }, outcome: (g >= 3).then_some(Outcome { blocked: g == 4, closed_empty: true }) }, &augs);
    }
    assert_eq!(buf.len(), 20, "capacity");
    assert_eq!(buf.grasps(), 3, "grasps no entry refers to are dropped");
    let pf4 = NewestSlots { after_failure: 4, always: 0 };
    let batch = buf.sample(&mut rng, 8, pf4, 8);
    let centre = side * side / 2 + side / 2;
    for s in &batch[4..] {
        assert_eq!(s.heightmap[centre], 4.0, "the newest (failed) grasp fills the last 4 slots");
        assert_eq!(s.reward, 0.0);
    }
    // Round trip through tensors (checkpoints).
    let back = ReplayBuffer::from_tensors(&buf.to_tensors()).unwrap();
    let mut r1 = rand::rngs::StdRng::seed_from_u64(7);
    let mut r2 = rand::rngs::StdRng::seed_from_u64(7);
    assert_eq!(buf.sample(&mut r1, 8, pf4, 8), back.sample(&mut r2, 8, pf4, 8));
    assert_eq!(batch[7].outcome, Some(Outcome { blocked: true, closed_empty: true }), "the outcome travels with the grasp");
    // A buffer saved before outcomes were recorded reads them as unknown.
    let old: Vec<_> = buf.to_tensors().into_iter().filter(|(n, _)| n != "outcomes").collect();
    let back = ReplayBuffer::from_tensors(&old).unwrap();
    assert!(back.sample(&mut r1, 8, NewestSlots::NONE, 8).iter().all(|s| s.outcome.is_none()));
    // A corrupt outcome code is refused by name, not read as unknown.
    let bad: Vec<_> = buf
        .to_tensors()
        .into_iter()
        .map(|(n, t)| if n == "outcomes" { (n, t.fill(7)) } else { (n, t) })
        .collect();
    let err = ReplayBuffer::from_tensors(&bad).unwrap_err();
    assert!(err.contains("outcome code 7"), "{err}");
    // Corrupt values are refused by name, not read into grasps that would index off the image.
    let spoil = |name: &str, f: &dyn Fn(&Tensor) -> Tensor| -> String {
        let named: Vec<_> = buf.to_tensors().into_iter().map(|(n, t)| if n == name { (n, f(&t)) } else { (n, t) }).collect();
        ReplayBuffer::from_tensors(&named).unwrap_err()
    };
    let e = spoil("entry_augments", &|t| t.fill(17.0));
    assert!(e.contains("augmentation") && e.contains("rotation 0..15"), "{e}");
    let e = spoil("heightmaps", &|t| t.fill(f64::NAN));
    assert!(e.contains("NaN"), "{e}");
    let e = spoil("grasp_ints", &|t| t.fill(-1));
    assert!(e.contains("negative"), "{e}");
    let e = spoil("rewards", &|t| t.fill(3.0));
    assert!(e.contains("reward 3"), "{e}");
    let e = spoil("heightmaps", &|t| Tensor::cat(&[t.flatten(0, -1), Tensor::zeros([5], (Kind::Float, Device::Cpu))], 0));
    assert!(e.contains("5 heights left over"), "{e}");
    // A buffer fits only an agent of its heightmap side and angle count (a resume checks it).
    buf.check_fits(side, 8).unwrap();
    assert!(buf.check_fits(32, 8).unwrap_err().contains("16-px heightmap, the run's view is 32 px"));
    assert!(buf.check_fits(side, 1).unwrap_err().contains("outside the 16-px image or 1 angles"));
}

/// The auxiliary outcome heads: their term is the cross-entropy of q2's outputs after the
/// primitives, at the executed angle, against the recorded outcome (grasps without one left
/// out); it leaves L1' and L2 as they were, SGD on it teaches the heads, and asking for it
/// without the heads is refused by name.
#[test]
fn auxiliary_outcome_heads_match_hand_computation() {
    let side = 32;
    let mut cfg = tiny(side, 8, 0).cfg.clone();
    cfg.q2.aux_outputs = 2;
    cfg.agent.aux_outcome_weight = 0.5;
    cfg.validate(side).unwrap();
    let mut agent = seeded_agent(3, &cfg, side, 8).unwrap();
    let mut batch = four_grasps(side);
    let outcomes = [Some((true, false)), Some((false, true)), None, Some((false, false))];
    for (s, o) in batch.iter_mut().zip(outcomes) {
        s.outcome = o.map(|(blocked, closed_empty)| Outcome { blocked, closed_empty });
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let (_, terms) = agent.loss(&batch, &mut rng).unwrap();
    let (l1, l2, _) = hand_losses(&agent, &batch, side, huber);
    let bce = |l: f64, y: f64| l.max(0.0) - l * y + (-l.abs()).exp().ln_1p();
    let head_logits = |agent: &Agent, s: &Sample| {
        let hm = agent.heightmaps(&[s.heightmap.as_slice()]);
        let out = agent.q2_output_logits(&agent.crops(&hm, &[(0, s.row, s.col)])).unwrap();
        (values(&out.select(1, 1))[s.angle], values(&out.select(1, 2))[s.angle])
    };
    let known: Vec<&Sample> = batch.iter().filter(|s| s.outcome.is_some()).collect();
    let (mut blocked, mut empty) = (0.0, 0.0);
    for s in &known {
        let (lb, le) = head_logits(&agent, s);
        let o = s.outcome.unwrap();
        blocked += bce(lb, o.blocked as u8 as f64) / known.len() as f64;
        empty += bce(le, o.closed_empty as u8 as f64) / known.len() as f64;
    }
    assert!((terms.aux - (blocked + empty)).abs() < 1e-5, "aux {} vs {}", terms.aux, blocked + empty);
    assert!((terms.l1 - l1).abs() < 1e-6 && (terms.l2 - l2).abs() < 1e-6, "L1' and L2 unchanged");
    assert!((terms.total - (l1 + l2 + 0.5 * terms.aux)).abs() < 1e-5, "total {terms:?}");

    // No recorded outcome: no term.
    let unknown: Vec<Sample> = batch.iter().map(|s| Sample { outcome: None, ..s.clone() }).collect();
    assert_eq!(agent.loss(&unknown, &mut rng).unwrap().1.aux, 0.0);

    // SGD teaches the heads: the blocked grasp's head rises above the others'.
    agent.opt2.lr = 1e-3;
    for _ in 0..100 {
        agent.sgd_step(&batch, &mut rng).unwrap();
    }
    let after: Vec<(f64, f64)> = batch.iter().map(|s| head_logits(&agent, s)).collect();
    assert!(after[0].0 > 0.0 && after[1].0 < 0.0 && after[3].0 < 0.0, "blocked head {after:?}");
    assert!(after[1].1 > 0.0 && after[0].1 < 0.0 && after[3].1 < 0.0, "closed-empty head {after:?}");

    let mut without = cfg.clone();
    without.q2.aux_outputs = 0;
    let err = without.validate(side).unwrap_err().to_string();
    assert!(err.contains("q2.aux_outputs"), "{err}");
}

#[test]
fn selection_respects_the_mask_and_refuses_bad_input() {
    let side = 32;
    let mut agent = tiny(side, 8, 0);
    let map = random_map(side, 1);
    let mut mask = Grid::filled(side, side, false);
    for (r, c) in [(10, 10), (12, 20), (20, 14)] {
        mask[(r, c)] = true;
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    for random in [true, false] {
        for _ in 0..20 {
            let ch = agent.select(&map, &mask, 0.01, random, &mut rng).unwrap();
            assert!(mask[(ch.row, ch.col)], "({}, {}) outside the mask", ch.row, ch.col);
            assert!(ch.angle < 8);
        }
    }
    let mut bad = map.clone();
    bad[5] = f32::NAN;
    assert!(agent.select(&bad, &mask, 0.01, false, &mut rng).unwrap_err().to_string().contains("NaN"));
    assert!(agent.select(&map[..100], &mask, 0.01, false, &mut rng).is_err());
}

/// `select_tempered` draws q2's angle at its own temperature: frozen at q2's best angle when
/// cold, spread over all 8 when hot, at the one pixel the mask allows; a temperature that is
/// not positive is refused in the config.
#[test]
fn the_angle_draw_has_its_own_temperature() {
    let side = 32;
    let mut agent = tiny(side, 8, 0);
    let map = random_map(side, 1);
    let mut mask = Grid::filled(side, side, false);
    mask[(12, 20)] = true;
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut draws = |angle_tau: f64| -> (std::collections::BTreeSet<usize>, Vec<f32>) {
        let mut seen = std::collections::BTreeSet::new();
        let mut q2 = vec![];
        // 100 uniform draws miss one of 8 angles with probability 8·(7/8)^100 ≈ 1e-5.
        for _ in 0..100 {
            let ch = agent.select_tempered(&map, &mask, 0.01, angle_tau, false, &mut rng).unwrap();
            assert_eq!((ch.row, ch.col), (12, 20));
            seen.insert(ch.angle);
            q2 = ch.q2;
        }
        (seen, q2)
    };
    let (cold, q2) = draws(1e-9);
    let best = (0..q2.len()).max_by(|&a, &b| q2[a].total_cmp(&q2[b])).unwrap();
    assert!(q2.iter().filter(|&&v| v == q2[best]).count() == 1, "q2 ties at its best angle: {q2:?}");
    assert_eq!(cold.into_iter().collect::<Vec<_>>(), vec![best], "q2 {q2:?}");
    let (hot, _) = draws(1e3);
    assert_eq!(hot.len(), 8, "a hot angle draw reached only {hot:?}");

    let mut cfg = LearnerConfig::fast();
    cfg.agent.train_angle_tau = Some(0.0);
    assert!(cfg.validate(128).unwrap_err().to_string().contains("temperatures"));
    cfg.agent.train_angle_tau = Some(0.02);
    cfg.validate(128).unwrap();
}

/// The whole pipeline is equivariant: a heightmap turned by 90° gives the turned q1 map, and
/// q2 on the turned crop gives the same values shifted by 4 angles (π/2). The turned crop is
/// the one at (side − c, r), one row past the turned grasp pixel (side − 1 − c, r): a crop has
/// an even side and its pixel at index crop/2, half a pixel past its centre (the original's
/// layout, kept), so the crop the agent takes at the turned pixel is this one moved by a pixel.
#[test]
fn rotated_scene_rotates_q1_and_shifts_q2() {
    for (downsample, centre) in [(1, false), (2, false), (2, true)] {
        let side = 32;
        let mut cfg = LearnerConfig::fast();
        cfg.q1 = Q1Config { rotations: 4, flip: true, fields: vec![1, 2], kernel: 3, head_channels: 3 };
        cfg.q1_downsample = downsample;
        cfg.q1_centre_input = centre;
        cfg.q2 = Q2Config { rotations: 16, fields: vec![1, 1], first_kernel: 5, block_kernel: 3, crop: 16, primitives: 1, aux_outputs: 0 };
        cfg.head_init_scale = 0.05; // zeroed heads would give constant maps, a check that cannot fail
        let agent = seeded_agent(8, &cfg, side, 8).unwrap();
        let map = random_map(side, 6);
        let hm = agent.heightmaps(&[map.as_slice()]);
        let turned = hm.rot90(1, [2, 3]);
        let a = agent.q1_map(&turned).unwrap();
        let b = agent.q1_map(&hm).unwrap().rot90(1, [2, 3]);
        let err = (&a - &b).abs().max().double_value(&[]);
        assert!(err < 1e-5, "q1 (downsample {downsample}, centred {centre}) rotation error {err}");
        let spread = (a.max() - a.min()).double_value(&[]);
        assert!(spread > 1e-4, "q1's map is constant ({spread}): the check would be empty");
        // Pixel (r, c) goes to (side−1−c, r) under rot90 (row→col). A crop's centre lies half a
        // pixel before its pixel (index crop/2), so the crop at (side−c, r) of the turned map is
        // exactly the turned crop at (r, c): q2 must give the same values shifted by 4 angles.
        let (r, c) = (12usize, 19usize);
        let crop = agent.crops(&hm, &[(0, r, c)]);
        let crop_turned = agent.crops(&turned, &[(0, side - c, r)]);
        assert!((crop.rot90(1, [2, 3]) - &crop_turned).abs().max().double_value(&[]) < 1e-7, "the turned crop");
        let q = values(&agent.q2_values(&crop).unwrap());
        let q_turned = values(&agent.q2_values(&crop_turned).unwrap());
        let spread = q.iter().copied().fold(f64::NEG_INFINITY, f64::max) - q.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(spread > 1e-4, "q2 values {q:?} do not depend on the angle: the check would be empty");
        for i in 0..8 {
            assert!((q_turned[(i + 4) % 8] - q[i]).abs() < 1e-5, "q2 angle {i}: {} vs {}", q_turned[(i + 4) % 8], q[i]);
        }
    }
}

#[test]
fn huber_matches_torch() {
    let a = Tensor::from_slice(&[0.2f32, 1.9]);
    let b = Tensor::from_slice(&[0.0f32, 0.0]);
    let t = a.smooth_l1_loss(&b, Reduction::Mean, 1.0).double_value(&[]);
    assert!((t - (huber(0.2, 0.0) + huber(1.9, 0.0)) / 2.0).abs() < 1e-6);
}

/// SGD fits a fixed batch: the loss falls and q2 moves towards each sample's reward.
#[test]
fn sgd_fits_a_fixed_batch() {
    let side = 32;
    let mut agent = tiny(side, 8, 0);
    agent.opt1.lr = 1e-3;
    agent.opt2.lr = 1e-3;
    let batch: Vec<Sample> = (0..6)
        .map(|i| Sample { heightmap: random_map(side, 20 + i), row: 12 + i as usize, col: 14, angle: i as usize % 8, reward: if i % 2 == 0 { 1.0 } else { 0.0 }, outcome: None })
        .collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let first = agent.loss(&batch, &mut rng).unwrap().1;
    for _ in 0..150 {
        agent.sgd_step(&batch, &mut rng).unwrap();
    }
    let last = agent.loss(&batch, &mut rng).unwrap().1;
    assert!(last.l2 < 0.25 * first.l2 && last.total < first.total, "loss {first:?} -> {last:?}");
    for s in &batch {
        let hm = agent.heightmaps(&[s.heightmap.as_slice()]);
        let q2 = values(&agent.q2_values(&agent.crops(&hm, &[(0, s.row, s.col)])).unwrap());
        assert!((q2[s.angle] - s.reward as f64).abs() < 0.3, "q2 {} for reward {}", q2[s.angle], s.reward);
    }
}

/// The direction of q2's angle shift matches the simulator's angle convention: a ridge turned
/// by +45° (from the rows towards the columns, the direction θ grows in) must move q2's
/// preferred angle by +2 indices. A 90° check cannot tell +4 from −4; this one tells +2 from −2.
/// (An untrained q2's values are too flat for the approximate 45° equivariance to order them
/// reliably, so q2 is first taught one orientation.)
#[test]
fn q2_angle_shift_follows_the_grasp_angle_convention() {
    let mut agent = seeded_agent(5, &LearnerConfig::fast(), 128, 16).unwrap();
    let crop = agent.cfg.q2.crop;
    let crop_bar = |phi: f32| -> Tensor { Tensor::from_slice(&bar(phi, crop, crop as f32 / 2.0 - 0.5)).view([1, 1, crop as i64, crop as i64]) };
    // Teach q2 on the bar along the rows (φ = 0) that only θ = π/2 (index 4, closing across
    // it) works. Equivariance must carry this to the turned bars: across a bar at φ = +45° is
    // θ = 135° (index 6), across one at φ = −45° is θ = 45° (index 2). A mirrored angle
    // convention would swap the two.
    let target = Tensor::from_slice(&[0.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]).view([1, 8]);
    for _ in 0..60 {
        agent.opt2.zero_grad();
        let loss = (agent.q2_values(&crop_bar(0.0)).unwrap() - &target).square().sum(Kind::Float);
        loss.backward();
        agent.opt2.step();
    }
    let argmax = |v: &[f64]| (0..v.len()).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap();
    let v0 = values(&agent.q2_values(&crop_bar(0.0)).unwrap());
    let plus = values(&agent.q2_values(&crop_bar(std::f32::consts::FRAC_PI_4)).unwrap());
    let minus = values(&agent.q2_values(&crop_bar(-std::f32::consts::FRAC_PI_4)).unwrap());
    assert_eq!(argmax(&v0), 4, "q2 did not learn the taught bar: {v0:?}");
    assert_eq!(argmax(&plus), 6, "bar at +45°: {plus:?}");
    assert_eq!(argmax(&minus), 2, "bar at −45°: {minus:?}");
}

/// The agent's tensor action mask (used to aim L1'' at the mask) and its choice mask are the
/// simulator's mask, or the agent's own dilation of it when `agent.mask_dilation` is set.
#[test]
fn agent_mask_matches_the_simulator_mask() {
    let view = sim::SimConfig::default().view;
    let agent = tiny(view.pixels, view.action_border, 10);
    let map = random_map(view.pixels, 4);
    // Some pixels below the threshold, some above, and a tall spot outside the action region.
    let mut map: Vec<f32> = map.iter().map(|v| v - 0.02).collect();
    map[3 * view.pixels + 3] = 0.1;
    let grid = Grid { rows: view.pixels, cols: view.pixels, data: map.clone() };
    let want = sim::mask::action_mask(&grid, &view, 0.005, 4);
    let got = agent.action_mask(&agent.heightmaps(&[map.as_slice()]));
    let got = Vec::<bool>::try_from(&got.flatten(0, -1)).unwrap();
    assert_eq!(got.iter().filter(|v| **v).count(), want.data.iter().filter(|v| **v).count());
    assert!(want.data.iter().any(|v| *v) && want.data.iter().any(|v| !*v), "test map must be partly masked");
    assert_eq!(got, want.data);

    // A run's own mask rule (another threshold and dilation) is followed too.
    let mut sim_cfg = SimConfig::default();
    sim_cfg.episode = sim::config::EpisodeConfig { mask_threshold: 0.012, mask_dilation: 2, ..Default::default() };
    let agent = agent.with_sim_rules(&sim_cfg).unwrap();
    let want2 = sim::mask::action_mask(&grid, &view, 0.012, 2);
    assert_ne!(want2.data, want.data, "the other rule must give another mask");
    let got = agent.action_mask(&agent.heightmaps(&[map.as_slice()]));
    assert_eq!(Vec::<bool>::try_from(&got.flatten(0, -1)).unwrap(), want2.data);
    assert_eq!(agent.mask_of(&grid, &view).data, want2.data, "choices use the run's rule too");

    // `agent.mask_dilation` replaces the run's dilation (keeping its threshold) in choices
    // and in L1''s tensor mask alike.
    let mut agent = agent;
    agent.cfg.agent.mask_dilation = Some(1);
    let agent = agent.with_sim_rules(&sim_cfg).unwrap();
    let want3 = sim::mask::action_mask(&grid, &view, 0.012, 1);
    assert!(want3.data.iter().filter(|v| **v).count() < want2.data.iter().filter(|v| **v).count());
    assert_eq!(agent.mask_of(&grid, &view).data, want3.data);
    let got = agent.action_mask(&agent.heightmaps(&[map.as_slice()]));
    assert_eq!(Vec::<bool>::try_from(&got.flatten(0, -1)).unwrap(), want3.data);
    // An agent built without a run's rules follows the key over the simulator's defaults.
    let fresh = seeded_agent(3, &agent.cfg, view.pixels, view.action_border).unwrap();
    assert_eq!(fresh.mask_of(&grid, &view).data, sim::mask::action_mask(&grid, &view, 0.005, 1).data);
}

/// `minus_grasp_z`: each crop minus the very height `sim::grasp_height` sends the fingertips to
/// at its pixel (edges included), for a run's own patch rule; the strip rule is refused.
#[test]
fn crops_minus_the_grasp_height_match_the_simulator() {
    let view = SimConfig::default().view;
    let n = view.pixels;
    let mut agent = tiny(n, view.action_border, 10);
    agent.cfg.agent.q2_input = learner::config::Q2Input::MinusGraspZ;
    let mut sim_cfg = SimConfig::default();
    sim_cfg.gripper.z_rule = sim::config::ZRule::Patch { half: 3, offset: 0.025, min: 0.006 };
    let agent = agent.with_sim_rules(&sim_cfg).unwrap();
    let mut map = random_map(n, 9);
    for v in map.iter_mut().take(n * 10) {
        *v = 0.0; // a flat floor along one edge, where the minimum height applies
    }
    let grid = Grid { rows: n, cols: n, data: map.clone() };
    let hm = agent.heightmaps(&[map.as_slice()]);
    let c = agent.cfg.q2.crop;
    for &(r, col) in &[(64usize, 64usize), (0, 5), (2, 127), (127, 127), (40, 90)] {
        let crop = agent.crops(&hm, &[(0, r, col)]);
        let got = Vec::<f32>::try_from(&crop.flatten(0, -1)).unwrap();
        let z = sim::grasp::grasp_height(&grid, r as f32, col as f32, 0.0, &sim_cfg.gripper.z_rule);
        // The grasp pixel sits at crop index (c/2, c/2).
        let centre = got[(c / 2) * c + c / 2];
        assert!((centre - (map[r * n + col] - z)).abs() < 1e-6, "pixel ({r}, {col}): {centre} vs {}", map[r * n + col] - z);
    }
    let mut strip = SimConfig::default();
    strip.gripper.z_rule = sim::config::ZRule::Strip { length: 32, width: 8, offset: 0.04, min: 0.01 };
    let mut err = tiny(n, view.action_border, 10);
    err.cfg.agent.q2_input = learner::config::Q2Input::MinusGraspZ;
    let msg = err.with_sim_rules(&strip).err().expect("strip rule must be refused").to_string();
    assert!(msg.contains("minus_grasp_z") && msg.contains("strip"), "{msg}");
    // A patch wider than the crop is refused too (it could not be read from the crop).
    let mut wide = SimConfig::default();
    wide.gripper.z_rule = sim::config::ZRule::Patch { half: 20, offset: 0.03, min: 0.004 };
    let mut err = tiny(n, view.action_border, 10);
    err.cfg.agent.q2_input = learner::config::Q2Input::MinusGraspZ;
    let msg = err.with_sim_rules(&wide).err().expect("a 41-px patch must be refused").to_string();
    assert!(msg.contains("41×41") && msg.contains("crop"), "{msg}");
}

/// The fast preset's untrained networks are neutral on any input: Q = 0.5 at every pixel and
/// angle, so the first policy is uniform and the first failure targets are not near 1.
#[test]
fn fast_preset_starts_at_one_half_everywhere() {
    let agent = seeded_agent(11, &LearnerConfig::fast(), 128, 16).unwrap();
    let map: Vec<f32> = random_map(128, 4).iter().map(|v| v * 3.0).collect();
    let hm = agent.heightmaps(&[map.as_slice()]);
    let q1 = agent.q1_map(&hm).unwrap();
    let q2 = agent.q2_values(&agent.crops(&hm, &[(0, 40, 70), (0, 64, 64)])).unwrap();
    for (name, q) in [("q1", q1), ("q2", q2)] {
        let dev = (q - 0.5).abs().max().double_value(&[]);
        assert!(dev < 1e-6, "untrained {name} is {dev} away from 0.5");
    }
}

/// `agent.q2_lr` gives q2 its own Adam rate; without it both networks use `agent.lr`; a
/// non-positive one is refused by name.
#[test]
fn q2_can_have_its_own_learning_rate() {
    let mut cfg = LearnerConfig::paper();
    cfg.q1 = Q1Config { rotations: 4, flip: true, fields: vec![1, 2], kernel: 3, head_channels: 0 };
    cfg.q2 = Q2Config { rotations: 16, fields: vec![1, 1], first_kernel: 5, block_kernel: 3, crop: 16, primitives: 1, aux_outputs: 0 };
    let same = seeded_agent(0, &cfg, 32, 8).unwrap();
    assert_eq!((same.opt1.lr, same.opt2.lr), (cfg.agent.lr, cfg.agent.lr));
    let cfg = cfg.with_overrides("[agent]\nlr = 1e-3\nq2_lr = 2e-4\n").unwrap();
    let own = seeded_agent(0, &cfg, 32, 8).unwrap();
    assert_eq!((own.opt1.lr, own.opt2.lr), (1e-3, 2e-4));
    let bad = cfg.with_overrides("[agent]\nq2_lr = 0.0\n").unwrap();
    let e = seeded_agent(0, &bad, 32, 8).err().expect("q2_lr = 0 must be refused").to_string();
    assert!(e.contains("q2_lr"), "{e}");
}

/// With `q1_centre_input`, q1 sees each (scaled, pooled) heightmap minus its own mean, so a
/// scene raised by a constant reads the same; without it q1 sees the heights as they are.
#[test]
fn centred_q1_input_ignores_a_constant_offset() {
    let side = 32;
    let mut cfg = LearnerConfig::fast();
    cfg.q1 = Q1Config { rotations: 4, flip: true, fields: vec![1, 2], kernel: 3, head_channels: 3 };
    cfg.q1_centre_input = true;
    let agent = seeded_agent(0, &cfg, side, 8).unwrap();
    let map = random_map(side, 3);
    let raised: Vec<f32> = map.iter().map(|h| h + 0.02).collect();
    let x = agent.q1_input(&agent.heightmaps(&[map.as_slice()]));
    let y = agent.q1_input(&agent.heightmaps(&[raised.as_slice()]));
    assert_eq!(x.size(), vec![1, 1, 16, 16], "pooled by q1_downsample = 2");
    assert!(x.mean(tch::Kind::Float).double_value(&[]).abs() < 1e-6);
    assert!((&x - &y).abs().max().double_value(&[]) < 1e-5);
    cfg.q1_centre_input = false;
    let plain = seeded_agent(0, &cfg, side, 8).unwrap();
    let x = plain.q1_input(&plain.heightmaps(&[map.as_slice()]));
    let y = plain.q1_input(&plain.heightmaps(&[raised.as_slice()]));
    let shift = (&y - &x).mean(tch::Kind::Float).double_value(&[]);
    assert!((shift - 0.02 * cfg.input_scale).abs() < 1e-4, "uncentred input moved by {shift}");
    // A fixed reference: heights minus the offset, scaled, whatever else is in the scene.
    cfg.q1_input_offset = Some(0.04);
    let fixed = seeded_agent(0, &cfg, side, 8).unwrap();
    let x = fixed.q1_input(&fixed.heightmaps(&[map.as_slice()]));
    let want = plain.q1_input(&plain.heightmaps(&[map.as_slice()])) - 0.04 * cfg.input_scale;
    assert!((&x - &want).abs().max().double_value(&[]) < 1e-5);
    let floor = fixed.q1_input(&fixed.heightmaps(&[vec![0.0f32; side * side].as_slice()]));
    assert!((floor + 0.04 * cfg.input_scale).abs().max().double_value(&[]) < 1e-6, "the floor reads −offset × scale");
    // One reference only, and a sane one.
    cfg.q1_centre_input = true;
    let e = cfg.validate(side).unwrap_err().to_string();
    assert!(e.contains("q1_input_offset") && e.contains("q1_centre_input"), "{e}");
    cfg.q1_centre_input = false;
    cfg.q1_input_offset = Some(f64::NAN);
    assert!(cfg.validate(side).unwrap_err().to_string().contains("q1_input_offset"));
}

/// The `fast` and `lite` q1s start with every ReLU'd stage more than 5 % active on a
/// simulated scene, for any seed: with two stem fields, a two-scalar head and raw heights,
/// some initialisations started (and stayed, for hundreds of grasps) with a stage passing
/// nothing on and a constant Q map.
#[test]
fn fast_q1_starts_with_no_dead_stage() {
    use sim::GraspEnv;
    let mut env = sim::BinPickingEnv::new(SimConfig::default()).unwrap();
    env.reset(5).unwrap();
    let side = env.view().pixels;
    let border = env.view().action_border;
    // With a fixed reference in place of the image mean too (`q1_input_offset`).
    let mut fixed = LearnerConfig::lite();
    (fixed.q1_centre_input, fixed.q1_input_offset) = (false, Some(0.04));
    for cfg in [LearnerConfig::fast(), LearnerConfig::lite(), fixed] {
        for seed in 0..8 {
            let agent = seeded_agent(seed, &cfg, side, border).unwrap();
            let hm = agent.heightmaps(&[env.observe().heightmap.data.as_slice()]);
            let activity = agent.q1.stage_activity(&agent.q1_input(&hm)).unwrap();
            for (stage, active) in &activity {
                assert!(*active > 0.05, "{} seed {seed}: q1 stage {stage} is only {active} active: {activity:?}", cfg.preset);
            }
        }
    }
}

/// With `rerank_pixels` = k, a non-random choice at a vanishing temperature is q2's best
/// (pixel, angle) among q1's k best mask pixels (which need not hold q1's best pixel's best
/// angle); with 0 it is q1's best pixel and q2's best angle there. Both by hand from the maps.
#[test]
fn reranking_picks_q2s_best_among_q1s_best_pixels() {
    let side = 32;
    let mut cfg = tiny(side, 8, 0).cfg.clone();
    cfg.precision = learner::config::Precision::F32;
    cfg.agent.crop_check = false;
    let map = random_map(side, 4);
    let mut mask = Grid::filled(side, side, false);
    let pixels = [(9, 9), (10, 16), (12, 20), (15, 11), (18, 18), (20, 14), (22, 22), (16, 9)];
    for &p in &pixels {
        mask[p] = true;
    }
    // The first initialisation whose q1 separates the 8 pixels: q1 is tiny, and where one of
    // its units is dead several pixels read exactly 0.5, a tie that the draw may break either
    // way. (A seed does not give the same initialisation on every CPU: seed 3 separates them
    // on the AMX machines this test was written on and ties six pixels on an AVX2-only EPYC,
    // so the seed is searched, not fixed.)
    let separated = |seed: i64| {
        let probe = seeded_agent(seed, &cfg, side, 8).unwrap();
        let hm = probe.heightmaps(&[&map]);
        let q1 = values(&probe.q1_map(&hm).unwrap().view([-1]));
        let mut by_q1: Vec<(usize, usize)> = pixels.to_vec();
        by_q1.sort_by(|a, b| q1[b.0 * side + b.1].total_cmp(&q1[a.0 * side + a.1]));
        let gap = by_q1.windows(2).map(|w| q1[w[0].0 * side + w[0].1] - q1[w[1].0 * side + w[1].1]).fold(f64::INFINITY, f64::min);
        (gap > 1e-5).then_some((seed, probe, hm, by_q1))
    };
    let (seed, probe, hm, by_q1) = (3..40).find_map(separated).expect("no initialisation of 37 separates the pixels by q1");
    let px: Vec<(usize, usize, usize)> = by_q1.iter().map(|&(r, c)| (0, r, c)).collect();
    let q2 = values(&probe.q2_values(&probe.crops(&hm, &px)).unwrap()); // (8 pixels × 8 angles)
    let best_among = |k: usize| -> ((usize, usize), usize) {
        let j = (0..k * 8).max_by(|&a, &b| q2[a].total_cmp(&q2[b])).unwrap();
        (by_q1[j / 8], j % 8)
    };
    let mut chosen = vec![];
    for k in [0, 3, 8] {
        cfg.agent.rerank_pixels = k;
        let mut agent = seeded_agent(seed, &cfg, side, 8).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(k as u64);
        let ch = agent.select(&map, &mask, 1e-7, false, &mut rng).unwrap();
        let (want_px, want_angle) = best_among(k.max(1));
        assert_eq!(((ch.row, ch.col), ch.angle), (want_px, want_angle), "rerank_pixels = {k}");
        let at = by_q1.iter().position(|&p| p == want_px).unwrap();
        for (a, v) in ch.q2.iter().enumerate() {
            assert!((*v as f64 - q2[at * 8 + a]).abs() < 1e-4, "rerank_pixels = {k}: q2 of the chosen pixel");
        }
        chosen.push(ch);
    }
    // The hand-made scene is only a test if reranking changes the choice somewhere.
    assert!(chosen.windows(2).any(|w| (w[0].row, w[0].col, w[0].angle) != (w[1].row, w[1].col, w[1].angle)), "reranking never changed the choice: {chosen:?}");
    // At a working temperature every draw stays on the mask.
    cfg.agent.rerank_pixels = 4;
    let mut agent = seeded_agent(seed, &cfg, side, 8).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    for _ in 0..20 {
        let ch = agent.select(&map, &mask, 0.01, false, &mut rng).unwrap();
        assert!(mask[(ch.row, ch.col)]);
    }
    cfg.agent.rerank_pixels = 10_000;
    let err = seeded_agent(seed, &cfg, side, 8).err().expect("10 000 crops per choice must be refused").to_string();
    assert!(err.contains("rerank_pixels"), "{err}");
}

/// The selection ensemble's q2 half: on a scene mirror-symmetric about the grasp pixel's
/// column, the mirrored crop is the crop itself, so the ensemble must rate θ and −θ alike
/// (index i and (8 − i) mod 8), which the C16 q2 alone does not. Its q1 half is the mean of
/// the pooling phases: a constant map stays that constant.
#[test]
fn selection_ensemble_is_mirror_symmetric() {
    let side = 32;
    let mut cfg = LearnerConfig::fast();
    cfg.q1 = Q1Config { rotations: 4, flip: true, fields: vec![1, 2], kernel: 3, head_channels: 3 };
    cfg.q2 = Q2Config { rotations: 16, fields: vec![1, 1], first_kernel: 5, block_kernel: 3, crop: 16, primitives: 1, aux_outputs: 0 };
    cfg.head_init_scale = 0.05;
    cfg.agent.ensemble = Ensemble::Test;
    let mut agent = seeded_agent(9, &cfg, side, 8).unwrap();
    // Training choices do not use it: the same networks read as they are.
    let hm0 = agent.heightmaps(&[random_map(side, 4).as_slice()]);
    let (a0, b0) = (agent.selection_q2_logits(&hm0, &[(0, 12, 14)]).unwrap(), agent.q2_logits(&agent.crops(&hm0, &[(0, 12, 14)])).unwrap());
    assert!((a0 - b0).abs().max().double_value(&[]) == 0.0, "Ensemble::Test outside an evaluation");
    agent.set_evaluating(true);
    let plain = { let mut c = cfg.clone(); c.agent.ensemble = Ensemble::Off; let mut p = seeded_agent(9, &c, side, 8).unwrap(); p.set_evaluating(true); p };
    let (r, c0) = (13usize, 16usize);
    // Asymmetric in rows, symmetric in columns about c0.
    let map: Vec<f32> = (0..side * side)
        .map(|i| {
            let (rr, cc) = ((i / side) as f32, (i % side) as f32);
            let dc = (cc - c0 as f32).abs();
            0.03 * (-((rr - 10.0).powi(2) + (dc - 3.0).powi(2)) / 6.0).exp() + 0.02 * (-((rr - 18.0).powi(2) + dc * dc) / 10.0).exp() * (rr / side as f32)
        })
        .collect();
    let hm = agent.heightmaps(&[map.as_slice()]);
    let e = values(&agent.selection_q2_logits(&hm, &[(0, r, c0)]).unwrap());
    let p = values(&plain.selection_q2_logits(&hm, &[(0, r, c0)]).unwrap());
    let asym = (1..8).map(|i| (p[i] - p[8 - i]).abs()).fold(0.0, f64::max);
    assert!(asym > 1e-4, "q2 alone is already mirror-symmetric here ({asym}): the check would be empty");
    for i in 0..8 {
        assert!((e[i] - e[(8 - i) % 8]).abs() < 1e-5, "ensemble angle {i}: {} vs {}", e[i], e[(8 - i) % 8]);
    }
    // Away from the mirror the two halves differ, so the ensemble is not q2 alone.
    let e_off = values(&agent.selection_q2_logits(&hm, &[(0, r, c0 + 3)]).unwrap());
    let p_off = values(&plain.selection_q2_logits(&hm, &[(0, r, c0 + 3)]).unwrap());
    assert!(e_off.iter().zip(&p_off).any(|(a, b)| (a - b).abs() > 1e-5));
    let flat = agent.heightmaps(&[vec![0.02f32; side * side].as_slice()]);
    let q = agent.selection_q1_logits(&flat).unwrap();
    let spread = (q.max() - q.min()).double_value(&[]);
    let q_plain = plain.q1_logits(&flat).unwrap();
    assert!((q - q_plain).abs().max().double_value(&[]) < 1e-5 && spread < 1e-5, "a flat scene: phases agree");
}

/// `agent.ensemble` takes its three names, and the booleans that the first version wrote
/// into run folders; anything else is refused by name.
#[test]
fn ensemble_setting_parses_names_and_old_booleans() {
    let base = LearnerConfig::fast();
    for (text, want) in [("\"off\"", Ensemble::Off), ("\"test\"", Ensemble::Test), ("\"always\"", Ensemble::Always), ("true", Ensemble::Always), ("false", Ensemble::Off)] {
        let cfg = base.with_overrides(&format!("[agent]\nensemble = {text}\n")).unwrap();
        assert_eq!(cfg.agent.ensemble, want, "ensemble = {text}");
    }
    let err = base.with_overrides("[agent]\nensemble = \"sometimes\"\n").unwrap_err().to_string();
    assert!(err.contains("sometimes") && err.contains("test"), "{err}");
}

/// `q2_step` trains q2 alone on L2: q1's weights stay bit for bit, q2's loss on the batch
/// falls, and it equals the joint loss's L2 term when the auxiliary heads are off.
#[test]
fn q2_step_trains_q2_alone() {
    let side = 32;
    let mut agent = tiny(side, 8, 0);
    let batch = four_grasps(side);
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let l2 = agent.loss(&batch, &mut rng).unwrap().1.l2;
    let before = agent.q2_loss(&batch).unwrap().double_value(&[]);
    assert!((before - l2).abs() < 1e-6, "q2's loss {before} vs the joint L2 {l2}");
    let q1_vars = |a: &Agent| a.q1.var_store().variables().into_iter().map(|(n, t)| (n, t.copy())).collect::<std::collections::BTreeMap<_, _>>();
    let q1_before = q1_vars(&agent);
    agent.opt2.lr = 1e-3;
    for _ in 0..150 {
        agent.q2_step(&batch).unwrap();
    }
    let after = agent.q2_loss(&batch).unwrap().double_value(&[]);
    assert!(after < 0.5 * before, "q2's loss {before} -> {after}");
    let q1_after = q1_vars(&agent);
    assert!(q1_before.len() == q1_after.len() && q1_before.iter().zip(&q1_after).all(|((n, a), (m, b))| n == m && a.equal(b)), "q1 must not change");
}

/// The finger-clearance tests' scene: a 64-px view at 3.125 mm per pixel (as the default
/// view), a 4-cm-tall block 6 px (1.9 cm) across the rows and 38 px (12 cm) along the columns,
/// and a mask that allows only the pixel (32, 32) on it.
fn block_scene() -> (usize, SimConfig, Vec<f32>, Grid<bool>) {
    let side = 64;
    let mut sim_cfg = SimConfig::default();
    sim_cfg.view.pixels = side;
    sim_cfg.view.size = 0.2;
    sim_cfg.tray.floor_size = 0.2;
    let map: Vec<f32> = (0..side * side)
        .map(|i| if (29..35).contains(&(i / side)) && (13..51).contains(&(i % side)) { 0.04 } else { 0.0 })
        .collect();
    let mut mask = Grid::filled(side, side, false);
    mask[(32, 32)] = true;
    (side, sim_cfg, map, mask)
}

/// `agent.finger_clearance`: at a pixel on a narrow, long block, every angle drawn (random or
/// by q2, hot enough that every angle would come up) is one whose open fingers land on the
/// floor beside the block; without the key the other angles are drawn too. Bad values are refused.
#[test]
fn finger_clearance_draws_only_clear_angles() {
    let (side, sim_cfg, map, mask) = block_scene();
    let grid = Grid { rows: side, cols: side, data: map.clone() };
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let mut drawn = |clearance: Option<f64>| {
        let mut agent = tiny(side, 8, 0);
        agent.cfg.agent.finger_clearance = clearance;
        let mut agent = agent.with_sim_rules(&sim_cfg).unwrap();
        let clear = agent.clear_angles(&grid, 32, 32);
        let mut seen = std::collections::BTreeSet::new();
        for random in [true, false] {
            for _ in 0..60 {
                let ch = agent.select_tempered(&map, &mask, 0.01, 1e3, random, &mut rng).unwrap();
                assert_eq!((ch.row, ch.col), (32, 32));
                seen.insert(ch.angle);
            }
        }
        (clear, seen)
    };
    let (clear, seen) = drawn(Some(0.005));
    // θ = 0 closes across the block (clear); θ = π/2 along it, onto the block (not clear).
    assert!(clear[0] && !clear[4], "clear angles {clear:?}");
    assert!(seen.iter().all(|&a| clear[a]), "drew {seen:?}, clear {clear:?}");
    let (all, seen_without) = drawn(None);
    assert_eq!(all, vec![true; 8]);
    assert!(seen_without.iter().any(|&a| !clear[a]), "without the check only {seen_without:?}");

    let mut cfg = LearnerConfig::fast();
    for bad in [-0.01, f64::NAN] {
        cfg.agent.finger_clearance = Some(bad);
        assert!(cfg.validate(128).unwrap_err().to_string().contains("finger_clearance"));
    }
}

/// With half-step angles at test, the finger-clearance check holds for the half steps too, on
/// the view turned by −π/16 that q2 rates them in: on the block of the test above, test
/// choices drawn hot enough to reach every clear angle draw exactly the clear half steps
/// (half step 2k + 1 is angle k of the turned view), never the ones closing along the block
/// (7, 8 and 9, within 12° of it) and always the ones beside the clear θ = 0; without the
/// check the steps along the block come up.
#[test]
fn finger_clearance_holds_for_half_step_angles() {
    let (side, sim_cfg, map, mask) = block_scene();
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let pi = std::f32::consts::PI;
    let mut steps = |clearance: Option<f64>| {
        let mut agent = tiny(side, 8, 0);
        agent.cfg.agent.finger_clearance = clearance;
        agent.cfg.agent.test_half_angles = true;
        let mut agent = agent.with_sim_rules(&sim_cfg).unwrap();
        let as_is = agent.clear_angles(&Grid { rows: side, cols: side, data: map.clone() }, 32, 32);
        let turned = learner::augment::turned_about(&map, side, 32, 32, -pi / 16.0);
        let turned = agent.clear_angles(&Grid { rows: side, cols: side, data: turned }, 32, 32);
        let clear: std::collections::BTreeSet<usize> = (0..16).filter(|&s| if s % 2 == 0 { as_is[s / 2] } else { turned[s / 2] }).collect();
        agent.set_evaluating(true);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..160 {
            let ch = agent.select_tempered(&map, &mask, 0.01, 1e3, false, &mut rng).unwrap();
            assert_eq!(ch.q2.len(), 16);
            let step = (ch.theta / (pi / 16.0)).round() as usize;
            assert!((ch.theta - step as f32 * pi / 16.0).abs() < 1e-5, "θ {} is not a half step", ch.theta);
            seen.insert(step);
        }
        (clear, seen)
    };
    let (clear, with) = steps(Some(0.005));
    assert_eq!(with, clear, "drawn with the check against the clear half steps");
    assert!([7, 8, 9].iter().all(|s| !with.contains(s)), "with the check, drew {with:?}");
    assert!([1, 15].iter().all(|s| with.contains(s)), "the half steps beside θ = 0 are clear: drew {with:?}");
    let (all, without) = steps(None);
    assert_eq!(all.len(), 16);
    assert!([7, 9].iter().any(|s| without.contains(s)), "without the check only {without:?}");
}

/// `turned_about` turns a map as `Augment` does (the convention the augmentation tests tie to
/// the simulator's grasp angles), about the pixel it is given, which stays in place.
#[test]
fn turned_about_matches_the_augmentation_turn() {
    let n = 33;
    let map = random_map(n, 11);
    let centre = (n - 1) / 2;
    for rot16 in 0..16u8 {
        let phi = rot16 as f32 * std::f32::consts::PI / 8.0;
        let ours = learner::augment::turned_about(&map, n, centre, centre, phi);
        let aug = Augment { rot16, t_row: 0.0, t_col: 0.0, flip: false }.apply(&map, n);
        for r in 0..n {
            for c in 0..n {
                let (dr, dc) = (r as f32 - centre as f32, c as f32 - centre as f32);
                // Inside this disc every source pixel is inside the map, where Augment's
                // zero fill and the edge repeat here cannot differ.
                if dr * dr + dc * dc <= 14.0 * 14.0 {
                    assert_eq!(ours[r * n + c], aug[r * n + c], "turn {rot16}·π/8 at ({r}, {c})");
                }
            }
        }
    }
    // About another pixel: that pixel keeps its value, a quarter turn moves its row
    // neighbour to its column neighbour (row → col is the positive sense), and the edge repeats.
    let (pr, pc) = (9, 20);
    let q = learner::augment::turned_about(&map, n, pr, pc, std::f32::consts::FRAC_PI_2);
    assert_eq!(q[pr * n + pc], map[pr * n + pc]);
    assert_eq!(q[pr * n + pc + 1], map[(pr + 1) * n + pc]);
    assert!(q.iter().all(|v| map.contains(v)));
}

/// With `agent.test_half_angles`, test choices rate the half-step angles too and execute the
/// one across a bar that lies between two of q2's angles; training choices keep q2's 8.
#[test]
fn half_step_angles_find_the_grasp_between_two_of_q2s_angles() {
    let mut cfg = LearnerConfig::fast();
    cfg.agent.test_half_angles = true;
    let mut agent = seeded_agent(5, &cfg, 128, 16).unwrap();
    let crop = agent.cfg.q2.crop;
    let pi = std::f32::consts::PI;
    let (n, p) = (128usize, 64usize);
    // Teach q2 that across a bar along the rows (θ = π/2, index 4) is the one grasp that
    // works, and across one at −π/8 θ = 3π/8 (index 3). Both are taught, not left to q2's C16
    // symmetry: on a pixel grid a turn by π/8 is only approximately a symmetry of q2, and a
    // barely trained q2 carries the first bar's answer poorly to the second. The crops are
    // cut from heightmaps as a choice cuts them (each minus its reference height), so the
    // views q2 rates at test are the taught ones up to the turn's interpolation; taught on
    // other inputs, q2 read ~0.12 at both candidate angles and which one led depended on the
    // CPU's rounding.
    let maps = [0.0, -pi / 8.0].map(|phi| bar(phi, n, p as f32));
    let crops = agent.crops(&agent.heightmaps(&[maps[0].as_slice(), maps[1].as_slice()]), &[(0, p, p), (1, p, p)]);
    assert_eq!(crops.size(), [2, 1, crop as i64, crop as i64]);
    let target = Tensor::from_slice(&[0.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]).view([2, 8]);
    for _ in 0..80 {
        agent.opt2.zero_grad();
        let loss = (agent.q2_values(&crops).unwrap() - &target).square().sum(Kind::Float);
        loss.backward();
        agent.opt2.step();
    }
    // Only the bar's centre pixel may be chosen, so the check is q2's angle alone.
    let mut mask = Grid { rows: n, cols: n, data: vec![false; n * n] };
    mask[(p, p)] = true;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    // Across a bar at φ is θ = φ + π/2: at φ = ±π/16 that is 9π/16 or 7π/16, half-step
    // angles 9 and 7, each read in the view turned by −π/16 where the bar lies as taught (at
    // 0 and at −π/8). A turn of the wrong sense would show the bar at −π/16 as taught at 0
    // and rate half-step 9 there.
    for (phi, want) in [(pi / 16.0, 9usize), (-pi / 16.0, 7)] {
        let hm = bar(phi, n, p as f32);
        agent.set_evaluating(true);
        let c = agent.select(&hm, &mask, 1e-4, false, &mut rng).unwrap();
        assert_eq!((c.row, c.col), (p, p));
        assert_eq!(c.q2.len(), 16, "test choices rate 16 angles");
        let best = (0..16).max_by(|&a, &b| c.q2[a].total_cmp(&c.q2[b])).unwrap();
        assert_eq!(best, want, "bar at {phi}: q2 over the 16 angles {:?}", c.q2);
        assert!((c.theta - want as f32 * pi / 16.0).abs() < 1e-6, "executed θ {} for half-step {want}", c.theta);
        assert_eq!(c.angle, want / 2);
        assert_eq!(c.action().theta, c.theta);
        // Training choices: q2's 8 angles, θ one of them.
        agent.set_evaluating(false);
        let t = agent.select(&hm, &mask, 1e-4, false, &mut rng).unwrap();
        assert_eq!(t.q2.len(), 8);
        assert_eq!(t.theta, sim::GraspAction::theta_of(t.angle, 8));
    }
}

/// `init_gain` rescales the He draw of every filter coefficient by √(gain / 2), in both
/// networks, and leaves the biases (zero) alone; at the same seed everything else is the
/// same draw. Halving the gain shrinks the untrained logits (the signal halves at every
/// ReLU layer instead of keeping its scale), which is what keeps e2cnn's untrained q1 at
/// Q ≈ 0.5; the check that the logits shrink would fail if the scale missed a layer kind.
#[test]
fn init_gain_rescales_every_filter_draw() {
    let mut cfg = LearnerConfig::fast();
    cfg.q1 = Q1Config { rotations: 4, flip: true, fields: vec![2, 4], kernel: 3, head_channels: 4 };
    cfg.q1_downsample = 1;
    cfg.q2 = Q2Config { rotations: 16, fields: vec![1, 2], first_kernel: 5, block_kernel: 3, crop: 16, primitives: 1, aux_outputs: 0 };
    cfg.head_init_scale = 1.0;
    let he = seeded_agent(11, &cfg, 32, 4).unwrap();
    cfg.init_gain = 1.0;
    let e2 = seeded_agent(11, &cfg, 32, 4).unwrap();
    let (mut filters, mut biases) = (0, 0);
    for (a, b) in [(he.q1.var_store(), e2.q1.var_store()), (he.q2.var_store(), e2.q2.var_store())] {
        let vb = b.variables();
        for (name, t) in a.variables() {
            let u = &vb[&name];
            if name.ends_with("weights") {
                let want = &t * (0.5f64).sqrt();
                assert!(u.allclose(&want, 1e-6, 1e-7, false), "{name}: not the He draw × 1/√2");
                filters += 1;
            } else {
                assert!(u.equal(&t), "{name} changed with the gain");
                biases += 1;
            }
        }
    }
    assert!(filters >= 10 && biases >= 5, "only {filters} filter and {biases} bias tensors seen");
    let map = random_map(32, 4);
    let logits = |ag: &Agent| {
        let hm = ag.heightmaps(&[map.as_slice()]);
        ag.q1_logits(&hm).unwrap().std(true).double_value(&[])
    };
    let (s_he, s_e2) = (logits(&he), logits(&e2));
    // Every path from q1's input to a logit passes the stem and the head's two
    // convolutions at least: (1/√2)³ ≈ 0.35 or less.
    assert!(s_e2 < 0.36 * s_he && s_e2 > 0.0, "untrained q1 logit spread {s_e2} at gain 1 against {s_he} at gain 2");
    cfg.init_gain = 0.0;
    let err = seeded_agent(11, &cfg, 32, 4).err().expect("gain 0 accepted").to_string();
    assert!(err.contains("init_gain"), "{err}");
}

/// Numbers a bad-input audit (stop 48) found accepted, running silently with no meaning, or
/// failing late (a NaN loss, an allocation abort, libtorch's own exception text): each is
/// refused by `validate`, with its key in the message, before any network is built.
#[test]
fn bad_numbers_in_a_learner_config_are_refused_by_name() {
    use learner::config::{Exploration, PixelsStep};
    let cases: Vec<(&str, Box<dyn Fn(&mut LearnerConfig)>)> = vec![
        ("preset", Box::new(|c| c.preset = "nonsense".into())),
        ("train_tau", Box::new(|c| c.agent.train_tau = f64::INFINITY)),
        ("test_tau", Box::new(|c| c.agent.test_tau = f64::NAN)),
        ("lr inf", Box::new(|c| c.agent.lr = f64::INFINITY)),
        ("weight_decay -1", Box::new(|c| c.agent.weight_decay = -1.0)),
        ("grad_clamp NaN", Box::new(|c| c.agent.grad_clamp = f64::NAN)),
        ("epsilon_greedy", Box::new(|c| c.agent.exploration = Exploration::EpsilonGreedy { start: f64::NAN, end: 2.0, over: 0 })),
        ("augment_translation_std", Box::new(|c| c.agent.augment_translation_std = f32::NAN)),
        ("augment_translation_std", Box::new(|c| c.agent.augment_translation_std = 1e30)),
        ("agent.boltzmann_pixels 100000", Box::new(|c| c.agent.boltzmann_pixels = 100_000)),
        ("boltzmann_pixels_schedule[0].pixels", Box::new(|c| c.agent.boltzmann_pixels_schedule = vec![PixelsStep { from: 10, pixels: 100_000 }])),
        ("agent.mask_dilation", Box::new(|c| c.agent.mask_dilation = Some(100_000))),
        ("input_scale NaN", Box::new(|c| c.input_scale = f64::NAN)),
        ("head_init_scale NaN", Box::new(|c| c.head_init_scale = f64::NAN)),
        ("eval_grasps 0", Box::new(|c| c.train.eval_grasps = 0)),
        ("test_q1_smooth 4", Box::new(|c| c.agent.test_q1_smooth = 4)),
        ("test_q1_smooth 17", Box::new(|c| c.agent.test_q1_smooth = 17)),
        ("test_q2_smooth 0.5", Box::new(|c| c.agent.test_q2_smooth = 0.5)),
        ("test_q2_smooth NaN", Box::new(|c| c.agent.test_q2_smooth = f64::NAN)),
    ];
    for (key, set) in cases {
        let mut c = LearnerConfig::fast();
        set(&mut c);
        let e = c.validate(128).err().unwrap_or_else(|| panic!("a bad {key} was accepted")).to_string();
        assert!(e.contains(key), "the error for a bad {key} must name it: {e}");
    }
    for name in ["fast", "lite", "paper"] {
        LearnerConfig::preset(name).unwrap().validate(128).unwrap();
    }
}

/// `agent.test_q1_smooth` rates a pixel by q1's window mean: a lone peak loses to a plateau
/// slightly below it, the image's edge averages only the pixels inside, and k = 1 is q1 itself.
#[test]
fn q1_smoothing_prefers_a_plateau_to_a_lone_peak() {
    let n = 16usize;
    let mut q = vec![0.0f32; n * n];
    q[3 * n + 3] = 1.0; // the lone peak
    for r in 9..12 {
        for c in 9..12 {
            q[r * n + c] = 0.8; // the plateau, centred at (10, 10)
        }
    }
    q[n - 1] = 0.9; // a corner pixel beside zeros
    let t = Tensor::from_slice(&q).view([1, 1, n as i64, n as i64]);
    let argmax = |t: &Tensor| t.view([-1]).argmax(0, false).int64_value(&[]) as usize;
    assert_eq!(argmax(&learner::agent::smooth_pixels(&t, 1)), 3 * n + 3);
    let s3 = learner::agent::smooth_pixels(&t, 3);
    assert_eq!(s3.size(), [1, 1, n as i64, n as i64]);
    assert_eq!(argmax(&s3), 10 * n + 10);
    assert!((s3.double_value(&[0, 0, 10, 10]) - 0.8).abs() < 1e-6);
    assert!((s3.double_value(&[0, 0, 3, 3]) - 1.0 / 9.0).abs() < 1e-6);
    // The corner's window holds 4 pixels of the image, not 9.
    assert!((s3.double_value(&[0, 0, 0, n as i64 - 1]) - 0.9 / 4.0).abs() < 1e-6);
}

/// `agent.test_q2_smooth` blends each angle with its two neighbours, wrapping at π, per pixel.
#[test]
fn q2_smoothing_blends_neighbouring_angles_and_wraps() {
    // Two pixels of 4 angles: a lone best angle at index 0 and a broad one at 2–3.
    let q2 = [0.9f32, 0.0, 0.6, 0.7, /* pixel 2 */ 0.5, 0.5, 0.5, 0.5];
    let s = learner::agent::smooth_angles(&q2, 4, 0.25);
    let want = [0.5 * 0.9 + 0.25 * (0.7 + 0.0), 0.5 * 0.0 + 0.25 * (0.9 + 0.6), 0.5 * 0.6 + 0.25 * (0.0 + 0.7), 0.5 * 0.7 + 0.25 * (0.6 + 0.9)];
    for (i, w) in want.iter().enumerate() {
        assert!((s[i] - w).abs() < 1e-6, "angle {i}: {} against {w}", s[i]);
    }
    assert!(s[4..].iter().all(|v| (v - 0.5).abs() < 1e-6), "a flat pixel stays flat: {:?}", &s[4..]);
    assert_eq!(learner::agent::smooth_angles(&q2, 4, 0.0), q2.to_vec());
}

/// The smoothing switches change test choices only: training choices from the same random
/// stream are the same with them on, and test choices with them on are the smoothed maps' best.
#[test]
fn smoothing_changes_test_choices_only() {
    let side = 32;
    let map = random_map(side, 3);
    let mask = Grid { rows: side, cols: side, data: vec![true; side * side] };
    let choices = |k: usize, w: f64, evaluating: bool| {
        let mut agent = tiny(side, 4, 0);
        agent.cfg.agent.test_q1_smooth = k;
        agent.cfg.agent.test_q2_smooth = w;
        agent.cfg.agent.crop_check = false;
        agent.set_evaluating(evaluating);
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        (0..6).map(|_| agent.select(&map, &mask, 0.05, false, &mut rng).unwrap()).map(|c| (c.row, c.col, c.angle)).collect::<Vec<_>>()
    };
    assert_eq!(choices(1, 0.0, false), choices(7, 0.4, false), "training choices moved");
    // At test, nearly greedy: the pixel is the smoothed q1's best inside the action border.
    let mut agent = tiny(side, 4, 0);
    agent.cfg.agent.test_q1_smooth = 7;
    agent.cfg.agent.crop_check = false;
    agent.set_evaluating(true);
    let hm = agent.heightmaps(&[map.as_slice()]);
    let q = learner::agent::smooth_pixels(&agent.q1_logits(&hm).unwrap().sigmoid(), 7);
    let v = Vec::<f32>::try_from(&q.view([-1]).to_kind(Kind::Float)).unwrap();
    let best = (4..side - 4).flat_map(|r| (4..side - 4).map(move |c| (r, c))).max_by(|a, b| v[a.0 * side + a.1].total_cmp(&v[b.0 * side + b.1])).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let c = agent.select(&map, &mask, 1e-6, false, &mut rng).unwrap();
    assert_eq!((c.row, c.col), best);
    let raw = learner::agent::smooth_pixels(&agent.q1_logits(&hm).unwrap().sigmoid(), 1);
    let raw = Vec::<f32>::try_from(&raw.view([-1]).to_kind(Kind::Float)).unwrap();
    assert_eq!(c.q1, raw[best.0 * side + best.1], "a choice reports q1 itself, not its window mean");
}
