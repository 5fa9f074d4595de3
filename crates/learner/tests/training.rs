//! Training end to end: a short smoke run, the checkpoint round trip, and resume after a kill.

mod common;

use common::{agent_state, dir, tiny_run};
use learner::train::{RunConfig, Trainer};
use learner::LearnerConfig;
use sim::SimConfig;
use tch::Device;

fn lines(p: &std::path::Path) -> usize {
    std::fs::read_to_string(p).map(|t| t.lines().filter(|l| !l.trim().is_empty()).count()).unwrap_or(0)
}

#[test]
fn smoke_training_writes_its_run_folder() {
    let run = dir("smoke");
    let mut t = Trainer::create(&run, tiny_run(10), Device::Cpu).unwrap();
    let p0 = t.evaluate(5).unwrap();
    assert_eq!(p0.grasps, 0);
    let mut losses = 0;
    for _ in 0..10 {
        let log = t.step().unwrap();
        if let Some(l) = log.loss {
            assert!(l.total.is_finite() && l.total >= 0.0);
            losses += 1;
        }
        assert!(log.total_ms > 0.0);
    }
    assert_eq!(losses, 7, "SGD from grasp 4 on");
    let p = t.evaluate(5).unwrap();
    assert_eq!(p.grasps, 10);
    assert!(p.train_success_last150.is_finite() && p.wall_s > 0.0, "{p:?}");
    t.checkpoint().unwrap();
    assert_eq!(lines(&run.join("grasps.jsonl")), 10);
    assert_eq!(lines(&run.join("metrics.jsonl")), 2);
    for f in ["config.toml", "checkpoint/q1.safetensors", "checkpoint/buffer.safetensors", "checkpoint/state.json", "models/q1_000010.safetensors"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    // A second run may not overwrite the first.
    assert!(Trainer::create(&run, tiny_run(10), Device::Cpu).err().unwrap().to_string().contains("not empty"));
    let _ = std::fs::remove_dir_all(&run);
}

/// Checkpoint, then "kill" (drop the trainer after more grasps and an evaluation than were
/// checkpointed), resume: both networks' weights and both optimisers come back exactly, the
/// logs are cut back to the checkpoint, the buffer, counters, random streams and the episode
/// under way come back so that the resumed run makes exactly the grasp the killed run made
/// first after the checkpoint, and training continues to the end.
#[test]
fn resume_after_a_kill_loses_nothing_saved() {
    let run = dir("resume");
    let mut t = Trainer::create(&run, tiny_run(14), Device::Cpu).unwrap();
    for _ in 0..8 {
        t.step().unwrap();
    }
    t.evaluate(3).unwrap();
    t.checkpoint().unwrap();
    let saved = agent_state(&t.agent);
    // These grasps and this evaluation are lost by the kill.
    let lost: Vec<_> = (0..3).map(|_| t.step().unwrap()).collect();
    assert!(lost[0].loss.is_some(), "the first lost grasp takes an SGD step, so the buffer and optimiser matter");
    t.evaluate(3).unwrap();
    drop(t);
    assert_eq!(lines(&run.join("grasps.jsonl")), 11);
    assert_eq!(lines(&run.join("metrics.jsonl")), 2);
    let mut r = Trainer::resume(&run, Device::Cpu).unwrap();
    assert_eq!(r.grasps_done(), 8);
    assert_eq!(lines(&run.join("grasps.jsonl")), 8, "grasp log cut back to the checkpoint");
    assert_eq!(lines(&run.join("metrics.jsonl")), 1, "metrics cut back to the checkpoint");
    assert_eq!(r.evals().len(), 1);
    assert!(agent_state(&r.agent) == saved, "q1, q2 and both optimisers restored exactly");
    // The resumed run repeats the killed run's first lost grasp: same episode, action and
    // outcome, and the same loss from the same batch and weights.
    let a = r.step().unwrap();
    let b = &lost[0];
    assert_eq!((a.grasp, a.episode, a.row, a.col, a.angle, a.reward), (b.grasp, b.episode, b.row, b.col, b.angle, b.reward));
    let (la, lb) = (a.loss.unwrap().total, b.loss.unwrap().total);
    assert!((la - lb).abs() <= 1e-6 * lb.abs().max(1.0), "resumed loss {la} vs the killed run's {lb}");
    while r.grasps_done() < 14 {
        r.step().unwrap();
    }
    r.checkpoint().unwrap();
    assert_eq!(lines(&run.join("grasps.jsonl")), 14);
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn damaged_checkpoints_are_refused_by_name() {
    let run = dir("damaged");
    let mut t = Trainer::create(&run, tiny_run(4), Device::Cpu).unwrap();
    for _ in 0..4 {
        t.step().unwrap();
    }
    t.checkpoint().unwrap();
    drop(t);
    let q1 = run.join("checkpoint/q1.safetensors");
    let bytes = std::fs::read(&q1).unwrap();
    std::fs::write(&q1, &bytes[..bytes.len() / 2]).unwrap();
    let e = Trainer::resume(&run, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("q1.safetensors"), "{e}");
    std::fs::write(&q1, &bytes).unwrap();
    // A buffer of another view (16-px heightmaps) is refused before its first SGD step.
    let buffer = run.join("checkpoint/buffer.safetensors");
    let saved_buffer = std::fs::read(&buffer).unwrap();
    let mut small = learner::replay::ReplayBuffer::new(10);
    small.push(learner::replay::Grasp { heightmap: vec![0.0; 16 * 16], side: 16, row: 8, col: 8, angle: 1, reward: 1.0, outcome: None }, &[]);
    tch::Tensor::write_safetensors(&small.to_tensors(), &buffer).unwrap();
    let e = Trainer::resume(&run, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("buffer.safetensors") && e.contains("16-px heightmap, the run's view is 128 px"), "{e}");
    std::fs::write(&buffer, &saved_buffer).unwrap();
    let saved_state = std::fs::read(run.join("checkpoint/state.json")).unwrap();
    std::fs::write(run.join("checkpoint/state.json"), "{ not json").unwrap();
    let e = Trainer::resume(&run, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("state.json") && e.contains("corrupt"), "{e}");
    // Counters that claim more grasps than the log holds belong to no state of this run.
    let state = run.join("checkpoint/state.json");
    let mut counters: serde_json::Value = serde_json::from_slice(&saved_state).unwrap();
    counters["grasps_done"] = serde_json::json!(999);
    std::fs::write(&state, counters.to_string()).unwrap();
    let e = Trainer::resume(&run, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("grasps.jsonl") && e.contains("holds 4 grasps but the checkpoint counts 999"), "{e}");
    // A checkpoint without its counters is refused, and nothing of the run is touched: before
    // stop 48 it restarted the run from grasp 0 over its logs and models.
    std::fs::remove_file(&state).unwrap();
    let before = folder_bytes(&run);
    let e = Trainer::resume(&run, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("no state.json") && e.contains("refusing to start the run over"), "{e}");
    assert_eq!(folder_bytes(&run), before, "a refused resume changed the run");
    let _ = std::fs::remove_dir_all(&run);
}

/// Every file under `d` (relative path and contents), sorted.
fn folder_bytes(d: &std::path::Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let mut out = vec![];
    let mut todo = vec![d.to_path_buf()];
    while let Some(p) = todo.pop() {
        for e in std::fs::read_dir(&p).unwrap() {
            let e = e.unwrap().path();
            if e.is_dir() {
                todo.push(e);
            } else {
                out.push((e.strip_prefix(d).unwrap().to_path_buf(), std::fs::read(&e).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// A run killed before its first checkpoint starts over on resume, but only once it is built:
/// one that cannot be built (its objects folder gone) keeps its logs as they were.
#[test]
fn a_resume_that_cannot_start_over_keeps_the_logs() {
    let run = dir("start-over");
    let mut t = Trainer::create(&run, tiny_run(3), Device::Cpu).unwrap();
    for _ in 0..2 {
        t.step().unwrap();
    }
    drop(t); // no checkpoint yet
    assert_eq!(lines(&run.join("grasps.jsonl")), 2);
    let cfg = run.join("config.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let gone = run.join("no-such-objects");
    std::fs::write(&cfg, text.replace("source = \"procedural\"", &format!("source = {{ mesh_dir = {:?} }}", gone.display().to_string()))).unwrap();
    let before = folder_bytes(&run);
    let e = Trainer::resume(&run, Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("no-such-objects"), "{e}");
    assert_eq!(folder_bytes(&run), before, "a failed start-over changed the run");
    std::fs::write(&cfg, text).unwrap();
    let r = Trainer::resume(&run, Device::Cpu).unwrap();
    assert_eq!(r.grasps_done(), 0);
    assert_eq!(lines(&run.join("grasps.jsonl")), 0, "the start-over cuts the log");
    let _ = std::fs::remove_dir_all(&run);
}

/// Evaluation-time adaptation takes `adapt_steps` SGD steps on each failed test grasp and
/// changes the networks only within the evaluation: after it the weights and optimisers are
/// exactly as before.
#[test]
fn adaptation_during_evaluation_is_undone() {
    let run = dir("adapt");
    let cfg = tiny_run(4);
    let mut t = Trainer::create(&run, cfg.clone(), Device::Cpu).unwrap();
    for _ in 0..4 {
        t.step().unwrap();
    }
    let before = agent_state(&t.agent);
    let snap = t.agent.snapshot();
    let mut rng = learner::train::stream(1, 2, 3);
    // One SGD step moves the weights; restoring the snapshot moves them back.
    let mut r2 = learner::train::stream(4, 5, 6);
    let s = learner::replay::Sample { heightmap: vec![0.01; 128 * 128], row: 64, col: 64, angle: 1, reward: 0.0, outcome: None };
    t.agent.sgd_step(&[s.clone(), s], &mut r2).unwrap();
    assert!(agent_state(&t.agent) != before);
    t.agent.restore(&snap);
    assert!(agent_state(&t.agent) == before);
    let protocol = learner::train::EvalProtocol { tau: 0.002, adapt_steps: 2, tau_raise: 0.0, avoid_repeats: 0 };
    let grasps = 6;
    let out = learner::train::evaluate(&mut t.agent, &mut sim::BinPickingEnv::new(cfg.sim.clone()).unwrap(), grasps, 9, &protocol, &mut rng).unwrap();
    let failures = grasps - (out.success_rate * grasps as f64).round() as usize;
    assert!(failures > 0, "the check needs a failed test grasp to adapt on (success rate {})", out.success_rate);
    assert_eq!(out.adapt_sgd_steps, 2 * failures, "2 steps per failed test grasp");
    assert!(agent_state(&t.agent) == before, "adaptation must be undone after the evaluation");
    // Without adaptation no step is taken.
    let plain = learner::train::EvalProtocol { adapt_steps: 0, ..protocol };
    let out = learner::train::evaluate(&mut t.agent, &mut sim::BinPickingEnv::new(cfg.sim.clone()).unwrap(), 2, 9, &plain, &mut rng).unwrap();
    assert_eq!(out.adapt_sgd_steps, 0);
    let _ = std::fs::remove_dir_all(&run);
}

/// Evaluations count the test grasps made with one object left: with one object dropped every
/// test grasp is one of them, and with six and two grasps none is. The per-object tallies
/// agree with both.
#[test]
fn evaluation_counts_the_grasps_at_the_last_object() {
    let run = dir("lastobj");
    let mut cfg = tiny_run(0);
    let t = Trainer::create(&run, cfg.clone(), Device::Cpu).unwrap();
    let mut agent = t.agent;
    let protocol = learner::train::EvalProtocol::greedy(0.002);
    cfg.sim.objects.count = 1;
    let mut rng = learner::train::stream(1, 2, 3);
    let out = learner::train::evaluate(&mut agent, &mut sim::BinPickingEnv::new(cfg.sim.clone()).unwrap(), 6, 9, &protocol, &mut rng).unwrap();
    assert_eq!(out.last_object_attempts, 6);
    assert_eq!(out.last_object_successes as f64, (out.success_rate * 6.0).round());
    assert_eq!(out.last_object_success(), Some(out.success_rate));
    // The per-object tallies add up to the totals, and with one object in the tray every
    // grasp at an object is at one alone.
    let tallied = |out: &learner::train::EvalOutcome| {
        let sum = |f: fn(&learner::train::ObjectTally) -> usize| out.objects.iter().map(f).sum::<usize>();
        (sum(|t| t.attempts), sum(|t| t.successes), sum(|t| t.alone_attempts), sum(|t| t.alone_successes))
    };
    assert_eq!(tallied(&out), (6, out.last_object_successes, 6, out.last_object_successes));
    assert!(out.objects.iter().all(|t| t.alone_attempts == t.attempts), "{:?}", out.objects);
    cfg.sim.objects.count = 6;
    let out = learner::train::evaluate(&mut agent, &mut sim::BinPickingEnv::new(cfg.sim.clone()).unwrap(), 2, 9, &protocol, &mut rng).unwrap();
    assert_eq!((out.last_object_attempts, out.last_object_success()), (0, None));
    let successes = (out.success_rate * 2.0).round() as usize;
    assert_eq!(tallied(&out), (2, successes, 0, 0));
    let failed: Vec<usize> = out.objects.iter().map(|t| t.attempts - t.successes).collect();
    assert!(failed.windows(2).all(|w| w[0] >= w[1]), "most failures first: {:?}", out.objects);
    let _ = std::fs::remove_dir_all(&run);
}

/// The real-robot test protocol's temperature and the repeat count: τ rises after each failure
/// and starts over after a success or in a new episode; a failure within 4 px of the failure
/// just before it (same episode) is a repeat.
#[test]
fn failure_streak_raises_the_temperature_and_counts_repeats() {
    use learner::train::{EvalProtocol, FailureStreak};
    let mut s = FailureStreak::new(&EvalProtocol { tau: 0.002, adapt_steps: 0, tau_raise: 0.01, avoid_repeats: 0 });
    s.record(50, 50, false);
    assert!((s.tau - 0.012).abs() < 1e-12);
    s.record(53, 46, false); // within 4 px in both: a repeat
    s.record(60, 46, false); // 7 rows away: not
    assert!((s.tau - 0.032).abs() < 1e-12);
    assert_eq!((s.failures, s.repeats), (3, 1));
    s.record(60, 46, true);
    assert_eq!(s.tau, 0.002);
    s.record(60, 46, false); // the spot of a success, not of a failure: not a repeat
    s.new_episode();
    assert_eq!(s.tau, 0.002);
    s.record(60, 46, false); // a new scene: not a repeat
    assert_eq!((s.failures, s.repeats), (5, 1));
    assert!((s.repeated_failures() - 0.2).abs() < 1e-12);
    // The paper's simulation protocol keeps τ fixed.
    let mut g = FailureStreak::new(&EvalProtocol::greedy(0.002));
    g.record(1, 1, false);
    assert_eq!(g.tau, 0.002);
}

/// `--avoid-repeats R`: the next choices leave out every pixel within R (row and column) of
/// each grasp that failed since the last success, the spots pile up over a streak and go after
/// a success or in a new episode, a mask the spots would empty stays whole, and off (R = 0)
/// the mask is untouched.
#[test]
fn failure_streak_leaves_failed_spots_out_of_the_mask() {
    use learner::train::{EvalProtocol, FailureStreak};
    use sim::Grid;
    let full = Grid::filled(20, 20, true);
    let left = |m: &Grid<bool>| m.data.iter().filter(|&&x| x).count();
    let mut s = FailureStreak::new(&EvalProtocol { avoid_repeats: 2, ..EvalProtocol::greedy(0.002) });
    assert_eq!(s.avoiding(full.clone()), full, "nothing has failed yet");
    s.record(10, 10, false);
    let m = s.avoiding(full.clone());
    assert_eq!(left(&m), 400 - 25);
    for (r, c) in [(8, 8), (12, 12), (8, 12), (10, 10)] {
        assert!(!m[(r, c)], "({r}, {c}) is within 2 px of the failure");
    }
    for (r, c) in [(7, 10), (10, 13), (13, 13)] {
        assert!(m[(r, c)], "({r}, {c}) is not");
    }
    // A second failure at the edge adds its clipped window; the first stays out.
    s.record(0, 19, false);
    let m = s.avoiding(full.clone());
    assert_eq!(left(&m), 400 - 25 - 9);
    assert!(!m[(10, 10)] && !m[(0, 19)] && !m[(2, 17)] && m[(3, 19)]);
    // The mask's own holes stay holes.
    let mut holed = full.clone();
    *holed.get_mut(19, 0) = false;
    assert!(!s.avoiding(holed)[(19, 0)]);
    // A mask that only the failed spots cover is kept whole.
    let mut only = Grid::filled(20, 20, false);
    *only.get_mut(11, 11) = true;
    assert_eq!(s.avoiding(only.clone()), only);
    s.record(5, 5, true);
    assert_eq!(s.avoiding(full.clone()), full, "a success forgets the failed spots");
    s.record(5, 5, false);
    s.new_episode();
    assert_eq!(s.avoiding(full.clone()), full, "so does a new episode");
    let mut off = FailureStreak::new(&EvalProtocol::greedy(0.002));
    off.record(10, 10, false);
    assert_eq!(off.avoiding(full.clone()), full);
}

/// A refused learner or simulator config names its problem and leaves no run folder behind.
#[test]
fn refused_configs_leave_no_run_folder() {
    let mut bad_learner = tiny_run(1);
    bad_learner.learner.agent.q2_lr = Some(-1.0);
    let mut bad_sim = tiny_run(1);
    bad_sim.sim.objects.count = 0;
    for (name, cfg, needle) in [("learner", bad_learner, "q2_lr"), ("sim", bad_sim, "objects.count")] {
        let d = dir(&format!("refused-{name}"));
        let e = Trainer::create(&d, cfg, Device::Cpu).err().expect("the config must be refused").to_string();
        assert!(e.contains(needle), "{name}: {e}");
        assert!(!d.exists(), "{name}: a refused run left {}", d.display());
    }
}

/// A run keeps the simulator it was trained in: a `config.toml` written before pad torsion
/// existed reads 0 (off), one that names it keeps its value, while a new run gets the 3-mm
/// default; a config that is not TOML is refused with the parser's reason.
#[test]
fn run_configs_written_before_pad_torsion_resume_without_it() {
    let fresh = RunConfig { learner: LearnerConfig::fast(), sim: SimConfig::default() };
    assert_eq!(fresh.sim.gripper.pad_torsion_radius, 0.003);
    let text = toml::to_string(&fresh).unwrap();
    assert_eq!(RunConfig::from_toml(&text).unwrap(), fresh);
    let old: String = text.lines().filter(|l| !l.starts_with("pad_torsion_radius")).map(|l| format!("{l}\n")).collect();
    assert_ne!(old, text, "the key was written");
    let read = RunConfig::from_toml(&old).unwrap();
    assert_eq!(read.sim.gripper.pad_torsion_radius, 0.0);
    assert_eq!(RunConfig { sim: SimConfig { gripper: sim::config::GripperConfig { pad_torsion_radius: 0.003, ..read.sim.gripper.clone() }, ..read.sim.clone() }, ..read }, fresh);
    let err = RunConfig::from_toml("[learner\n").unwrap_err();
    assert!(err.contains("line 1"), "{err}");
}

/// The same for the mesh scale rule: a run written before stop 57 sized its meshes in their
/// own frame and keeps doing so; a new run gets the original's drop-pose rule.
#[test]
fn run_configs_written_before_the_drop_pose_scale_keep_the_mesh_frame() {
    use sim::config::MeshScaleRule;
    let fresh = RunConfig { learner: LearnerConfig::fast(), sim: SimConfig::default() };
    assert_eq!(fresh.sim.objects.mesh_scale_rule, MeshScaleRule::DropPose);
    let text = toml::to_string(&fresh).unwrap();
    assert_eq!(RunConfig::from_toml(&text).unwrap(), fresh);
    let old: String = text.lines().filter(|l| !l.starts_with("mesh_scale_rule")).map(|l| format!("{l}\n")).collect();
    assert_ne!(old, text, "the key was written");
    let read = RunConfig::from_toml(&old).unwrap();
    assert_eq!(read.sim.objects.mesh_scale_rule, MeshScaleRule::MeshFrame);
    let mut back = read.clone();
    back.sim.objects.mesh_scale_rule = MeshScaleRule::DropPose;
    assert_eq!(back, fresh);
}
