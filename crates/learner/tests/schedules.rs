//! `agent.lr_schedule` and `agent.boltzmann_pixels_schedule`, in a test binary of their own:
//! their check is bit-for-bit equality of two training runs, and the tests of one binary run
//! in parallel threads that share libtorch's global generator and thread count (the
//! kernel-basis build sets one thread while it runs), either of which would make two identical
//! runs differ in their last bits; so each run-comparing test here holds `torch_rng` throughout.

mod common;

use common::{dir, q1_weights, tiny_run, torch_rng};
use learner::config::{LrStep, PixelsStep};
use learner::train::Trainer;
use learner::LearnerConfig;
use tch::Device;

/// `agent.lr_schedule` changes Adam's rate at its grasp exactly as stopping the run there and
/// resuming it with `lr` edited in its config.toml does; without the step the weights differ.
#[test]
fn a_scheduled_rate_equals_resuming_with_the_rate_edited() {
    let _serial = torch_rng();
    let fast_rate = 5e-2;
    let mut scheduled = tiny_run(8);
    scheduled.learner.agent.lr_schedule = vec![LrStep { from: 5, lr: fast_rate }];
    let (a, run_a) = trained("lr-scheduled", scheduled);
    assert_eq!(a.agent.opt1.lr, fast_rate);
    let (unedited, edited) = resumed_with_an_edit("lr-resumed", "\nlr = 0.0003\n", &format!("\nlr = {fast_rate}\n"));
    assert_ne!(q1_weights(&a), unedited, "the schedule changed the training");
    assert_eq!(q1_weights(&a), edited, "same weights after 8 grasps");
    let _ = std::fs::remove_dir_all(&run_a);
}

/// A run of `cfg` trained to its end, and its folder.
fn trained(name: &str, cfg: learner::train::RunConfig) -> (Trainer, std::path::PathBuf) {
    let run = dir(name);
    let grasps = cfg.learner.train.grasps;
    let mut t = Trainer::create(&run, cfg, Device::Cpu).unwrap();
    while t.grasps_done() < grasps {
        t.step().unwrap();
    }
    (t, run)
}

/// `tiny_run(8)` without schedules, checkpointed after 5 grasps and killed after 8: its q1
/// weights then, and after resuming from 5 with `old` replaced by `new` in its config.toml.
fn resumed_with_an_edit(name: &str, old: &str, new: &str) -> (Vec<f32>, Vec<f32>) {
    let run = dir(name);
    let mut b = Trainer::create(&run, tiny_run(8), Device::Cpu).unwrap();
    while b.grasps_done() < 5 {
        b.step().unwrap();
    }
    b.checkpoint().unwrap();
    while b.grasps_done() < 8 {
        b.step().unwrap();
    }
    let unedited = q1_weights(&b);
    drop(b);
    let cfg = run.join("config.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains(old), "{text}");
    std::fs::write(&cfg, text.replace(old, new)).unwrap();
    let mut b = Trainer::resume(&run, Device::Cpu).unwrap();
    assert_eq!(b.grasps_done(), 5);
    while b.grasps_done() < 8 {
        b.step().unwrap();
    }
    let edited = q1_weights(&b);
    let _ = std::fs::remove_dir_all(&run);
    (unedited, edited)
}

#[test]
fn lr_schedules_out_of_order_or_without_a_positive_rate_are_refused() {
    let mut l = LearnerConfig::fast();
    l.agent.lr_schedule = vec![LrStep { from: 150, lr: 3e-4 }, LrStep { from: 150, lr: 1e-4 }];
    let e = l.validate(128).unwrap_err().to_string();
    assert!(e.contains("lr_schedule[1]") && e.contains("greater"), "{e}");
    l.agent.lr_schedule = vec![LrStep { from: 150, lr: f64::NAN }];
    let e = l.validate(128).unwrap_err().to_string();
    assert!(e.contains("lr_schedule[0]") && e.contains("> 0"), "{e}");
    l.agent.lr_schedule = vec![LrStep { from: 150, lr: 3e-4 }, LrStep { from: 300, lr: 1e-4 }];
    l.validate(128).unwrap();
    l.agent.q2_lr = Some(6e-4);
    let close = |(a, b): (f64, f64), (x, y): (f64, f64)| (a - x).abs() < 1e-12 && (b - y).abs() < 1e-12;
    assert!(close(l.agent.lr_at(149), (3e-4, 6e-4)));
    assert!(close(l.agent.lr_at(150), (3e-4, 6e-4)));
    assert!(close(l.agent.lr_at(299), (3e-4, 6e-4)));
    assert!(close(l.agent.lr_at(300), (1e-4, 2e-4)));
    l.agent.lr_schedule.clear();
    assert_eq!(l.agent.lr_at(10_000), (3e-4, 6e-4), "exactly the configured rates without a schedule");
    let from_toml = LearnerConfig::fast().with_overrides("[agent]\nlr_schedule = [{ from = 150, lr = 1e-4 }]\n").unwrap();
    assert_eq!(from_toml.agent.lr_schedule, vec![LrStep { from: 150, lr: 1e-4 }]);
}

/// `agent.boltzmann_pixels_schedule` changes k of L1'' at its grasp exactly as stopping the run
/// there and resuming it with `boltzmann_pixels` edited in its config.toml does; without the
/// step the weights differ.
#[test]
fn scheduled_l1_pixels_equal_resuming_with_the_pixels_edited() {
    let _serial = torch_rng();
    let mut scheduled = tiny_run(8);
    assert_eq!(scheduled.learner.agent.boltzmann_pixels, 2);
    scheduled.learner.agent.boltzmann_pixels_schedule = vec![PixelsStep { from: 5, pixels: 1 }];
    let run_0 = dir("pixels-unstarted");
    let unstarted = Trainer::create(&run_0, scheduled.clone(), Device::Cpu).unwrap();
    assert_eq!(unstarted.agent.l1b_pixels(), 2, "the configured k before the first step");
    drop(unstarted);
    let _ = std::fs::remove_dir_all(&run_0);
    let (a, run_a) = trained("pixels-scheduled", scheduled);
    assert_eq!(a.agent.l1b_pixels(), 1);
    let (unedited, edited) = resumed_with_an_edit("pixels-resumed", "\nboltzmann_pixels = 2\n", "\nboltzmann_pixels = 1\n");
    assert_ne!(q1_weights(&a), unedited, "the schedule changed the training");
    assert_eq!(q1_weights(&a), edited, "same weights after 8 grasps");
    let _ = std::fs::remove_dir_all(&run_a);
}

#[test]
fn pixel_schedules_out_of_order_are_refused_and_steps_apply_from_their_grasp() {
    let mut l = LearnerConfig::fast();
    l.agent.boltzmann_pixels_schedule = vec![PixelsStep { from: 150, pixels: 3 }, PixelsStep { from: 100, pixels: 1 }];
    let e = l.validate(128).unwrap_err().to_string();
    assert!(e.contains("boltzmann_pixels_schedule[1]") && e.contains("greater"), "{e}");
    l.agent.boltzmann_pixels_schedule = vec![PixelsStep { from: 150, pixels: 3 }, PixelsStep { from: 300, pixels: 0 }];
    l.validate(128).unwrap();
    let at: Vec<usize> = [0, 149, 150, 299, 300, 10_000].iter().map(|&g| l.agent.boltzmann_pixels_at(g)).collect();
    assert_eq!(at, vec![10, 10, 3, 3, 0, 0]);
    l.agent.boltzmann_pixels_schedule.clear();
    assert_eq!(l.agent.boltzmann_pixels_at(10_000), 10, "boltzmann_pixels throughout without a schedule");
    let from_toml = LearnerConfig::fast().with_overrides("[agent]\nboltzmann_pixels_schedule = [{ from = 150, pixels = 3 }]\n").unwrap();
    assert_eq!(from_toml.agent.boltzmann_pixels_schedule, vec![PixelsStep { from: 150, pixels: 3 }]);
    let e = LearnerConfig::fast().with_overrides("[agent]\nboltzmann_pixels_schedule = [{ from = 150, k = 3 }]\n").unwrap_err().to_string();
    assert!(e.contains("unknown field `k`") && e.contains("`pixels`"), "{e}");
}

/// `fast` hands L1'' from 10 to 3 pixels at 150 grasps wherever the CPU lacks AMX (f32, or
/// bf16 on AVX-512 BF16) and with AMX keeps 10; `lite`
/// (3 throughout) carries no schedule; a learner config that sets `boltzmann_pixels` alone
/// means that k throughout, and one that also gives a schedule keeps it.
#[test]
fn fast_hands_over_without_amx_and_a_k_set_alone_holds_throughout() {
    use equi::Precision;
    let fast = LearnerConfig::fast();
    let amx = Precision::cpu_has_amx_bf16();
    let want = if amx { Vec::new() } else { vec![PixelsStep { from: 150, pixels: 3 }] };
    assert_eq!(fast.agent.boltzmann_pixels_schedule, want, "precision {:?}, AMX {amx}", fast.precision);
    assert!(!amx || fast.precision == Precision::Bf16, "a CPU with AMX computes `fast` in bf16");
    assert_eq!(fast.agent.boltzmann_pixels, 10);
    fast.validate(128).unwrap();
    let lite = LearnerConfig::lite();
    assert!(lite.agent.boltzmann_pixels_schedule.is_empty());
    assert_eq!((lite.agent.boltzmann_pixels_at(0), lite.agent.boltzmann_pixels_at(10_000)), (3, 3));
    // Whatever the CPU, start from the f32 preset's schedule.
    let mut f32_fast = LearnerConfig::fast();
    f32_fast.agent.boltzmann_pixels_schedule = vec![PixelsStep { from: 150, pixels: 3 }];
    assert_eq!((f32_fast.agent.boltzmann_pixels_at(149), f32_fast.agent.boltzmann_pixels_at(150)), (10, 3));
    let k20 = f32_fast.with_overrides("[agent]\nboltzmann_pixels = 20\n").unwrap();
    assert!(k20.agent.boltzmann_pixels_schedule.is_empty());
    assert_eq!(k20.agent.boltzmann_pixels_at(10_000), 20, "k = 20 throughout");
    let both = f32_fast.with_overrides("[agent]\nboltzmann_pixels = 20\nboltzmann_pixels_schedule = [{ from = 300, pixels = 5 }]\n").unwrap();
    assert_eq!((both.agent.boltzmann_pixels_at(299), both.agent.boltzmann_pixels_at(300)), (20, 5));
    let other_key = f32_fast.with_overrides("[agent]\nlr = 1e-4\n").unwrap();
    assert_eq!(other_key.agent.boltzmann_pixels_schedule, vec![PixelsStep { from: 150, pixels: 3 }], "other keys keep the preset's schedule");
}

/// `AgentConfig::schedules_from(G)` (what `bench train --at-grasp G` times) trains at every
/// grasp i with the rates and k of grasp G + i of the config it came from, q2's own rate
/// included, and still validates.
#[test]
fn schedules_moved_on_by_g_grasps_read_at_i_what_the_original_reads_at_g_plus_i() {
    let mut l = LearnerConfig::fast();
    l.agent.q2_lr = Some(6e-4);
    l.agent.lr_schedule = vec![LrStep { from: 100, lr: 2e-4 }, LrStep { from: 300, lr: 1e-4 }];
    l.agent.boltzmann_pixels_schedule = vec![PixelsStep { from: 150, pixels: 3 }, PixelsStep { from: 400, pixels: 1 }];
    l.validate(128).unwrap();
    for g in [0, 1, 99, 100, 149, 150, 151, 299, 300, 399, 400, 1000] {
        let mut moved = l.clone();
        moved.agent = l.agent.schedules_from(g);
        moved.validate(128).unwrap();
        for i in [0, 1, 49, 50, 51, 149, 150, 151, 249, 250, 300, 2000] {
            let (a, b) = (moved.agent.lr_at(i), l.agent.lr_at(g + i));
            assert!((a.0 - b.0).abs() < 1e-15 && (a.1 - b.1).abs() < 1e-15, "lr at {g} + {i}: {a:?} against {b:?}");
            assert_eq!(moved.agent.boltzmann_pixels_at(i), l.agent.boltzmann_pixels_at(g + i), "k at {g} + {i}");
        }
    }
    let f = l.agent.schedules_from(150);
    assert_eq!((f.boltzmann_pixels, f.boltzmann_pixels_schedule.clone()), (3, vec![PixelsStep { from: 250, pixels: 1 }]));
    assert_eq!(f.lr_schedule, vec![LrStep { from: 150, lr: 1e-4 }]);
    assert_eq!(l.agent.schedules_from(0), l.agent, "moved on by nothing, the same config");
}
