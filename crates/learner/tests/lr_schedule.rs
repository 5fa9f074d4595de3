//! `agent.lr_schedule`, in a test binary of its own: its check is bit-for-bit equality of two
//! training runs, and the tests of one binary run in parallel threads that share libtorch's
//! global generator and thread count (the kernel-basis build sets one thread while it runs),
//! either of which would make two identical runs differ in their last bits.

mod common;

use common::{dir, q1_weights, tiny_run};
use learner::config::LrStep;
use learner::train::Trainer;
use learner::LearnerConfig;
use tch::Device;

/// `agent.lr_schedule` changes Adam's rate at its grasp exactly as stopping the run there and
/// resuming it with `lr` edited in its config.toml does; without the step the weights differ.
#[test]
fn a_scheduled_rate_equals_resuming_with_the_rate_edited() {
    let fast_rate = 5e-2;
    let mut scheduled = tiny_run(8);
    scheduled.learner.agent.lr_schedule = vec![LrStep { from: 5, lr: fast_rate }];
    let run_a = dir("lr-scheduled");
    let mut a = Trainer::create(&run_a, scheduled, Device::Cpu).unwrap();
    while a.grasps_done() < 8 {
        a.step().unwrap();
    }
    assert_eq!(a.agent.opt1.lr, fast_rate);

    // The same run without the schedule, checkpointed after 5 grasps and killed after 8.
    let run_b = dir("lr-resumed");
    let mut b = Trainer::create(&run_b, tiny_run(8), Device::Cpu).unwrap();
    while b.grasps_done() < 5 {
        b.step().unwrap();
    }
    b.checkpoint().unwrap();
    while b.grasps_done() < 8 {
        b.step().unwrap();
    }
    let constant_rate = q1_weights(&b);
    drop(b);
    assert_ne!(q1_weights(&a), constant_rate, "the schedule changed the training");
    let cfg = run_b.join("config.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains("\nlr = 0.0003\n"), "{text}");
    std::fs::write(&cfg, text.replace("\nlr = 0.0003\n", &format!("\nlr = {fast_rate}\n"))).unwrap();
    let mut b = Trainer::resume(&run_b, Device::Cpu).unwrap();
    assert_eq!(b.grasps_done(), 5);
    while b.grasps_done() < 8 {
        b.step().unwrap();
    }
    assert_eq!(q1_weights(&a), q1_weights(&b), "same weights after 8 grasps");
    for r in [run_a, run_b] {
        let _ = std::fs::remove_dir_all(&r);
    }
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
