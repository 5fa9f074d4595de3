//! The replay buffer (original-implementation.md §3.5–3.6).
//!
//! Each real grasp is kept once (its heightmap and action) together with the augmentations
//! drawn for it; every (grasp, augmentation) pair is one buffer entry, exactly as if the
//! augmented copies were stored, at 1/8 of the memory. Entries leave FIFO at `capacity`.
//! Sampling is uniform with replacement; the last slots of a batch can be given to the newest
//! entries (the newest grasp's augmented copies): `NewestSlots::after_failure` of them when
//! the newest grasp failed (the paper's failure prioritising), `NewestSlots::always` of them
//! whatever its outcome; the larger applies.

use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

use crate::augment::Augment;

/// How many batch slots the newest entries take (see the module note).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NewestSlots {
    /// When the newest grasp failed (`agent.prioritise_failures`).
    pub after_failure: usize,
    /// Whatever the newest grasp's outcome (`agent.newest_in_batch`).
    pub always: usize,
}

impl NewestSlots {
    /// Uniform batches, nothing prioritised.
    pub const NONE: NewestSlots = NewestSlots { after_failure: 0, always: 0 };

    /// The slots for a batch when the newest grasp failed or not.
    fn count(self, newest_failed: bool) -> usize {
        if newest_failed { self.after_failure.max(self.always) } else { self.always }
    }
}

/// One real grasp as it happened.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// Heightmap (side × side), metres above the floor.
    pub heightmap: Vec<f32>,
    pub side: usize,
    /// Heightmap pixel of the grasp and its angle index (θ = index·π/angles).
    pub row: usize,
    pub col: usize,
    pub angle: usize,
    pub reward: f32,
    /// How the grasp went, for the auxiliary outcome heads; None where unknown (a buffer
    /// saved before it was recorded).
    #[serde(default)]
    pub outcome: Option<Outcome>,
}

/// What a robot measures about a grasp besides its reward: whether the descent was stopped
/// by something under the fingers (the arm's force or position error) and whether the
/// fingers closed on nothing (the gripper's width).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Outcome {
    pub blocked: bool,
    pub closed_empty: bool,
}

impl From<&sim::StepOutcome> for Outcome {
    fn from(o: &sim::StepOutcome) -> Outcome {
        Outcome { blocked: o.report.blocked, closed_empty: o.report.closed_empty }
    }
}

impl Outcome {
    fn code(o: Option<Outcome>) -> i64 {
        o.map_or(-1, |o| o.blocked as i64 | (o.closed_empty as i64) << 1)
    }
    /// The inverse of `code`; None for a value no buffer writes.
    fn from_code(c: i64) -> Option<Option<Outcome>> {
        match c {
            -1 => Some(None),
            0..=3 => Some(Some(Outcome { blocked: c & 1 != 0, closed_empty: c & 2 != 0 })),
            _ => None,
        }
    }
}

/// A sampled training example: a grasp seen through one augmentation.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub heightmap: Vec<f32>,
    pub row: usize,
    pub col: usize,
    pub angle: usize,
    pub reward: f32,
    pub outcome: Option<Outcome>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ReplayBuffer {
    pub capacity: usize,
    /// Real grasps, oldest first; `first_id` is the id of grasps[0].
    grasps: VecDeque<Grasp>,
    first_id: u64,
    /// (grasp id, augmentation), oldest first.
    entries: VecDeque<(u64, Augment)>,
}

impl ReplayBuffer {
    pub fn new(capacity: usize) -> Self {
        ReplayBuffer { capacity: capacity.max(1), ..Default::default() }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
    pub fn grasps(&self) -> usize {
        self.grasps.len()
    }

    /// Stores a grasp with its augmentations (an empty list stores the grasp itself once).
    pub fn push(&mut self, grasp: Grasp, augments: &[Augment]) {
        let id = self.first_id + self.grasps.len() as u64;
        self.grasps.push_back(grasp);
        if augments.is_empty() {
            self.entries.push_back((id, Augment::IDENTITY));
        }
        for a in augments {
            self.entries.push_back((id, *a));
        }
        while self.entries.len() > self.capacity {
            self.entries.pop_front();
        }
        // Drop grasps no entry refers to any more.
        let oldest = self.entries.front().map_or(id + 1, |e| e.0);
        while self.first_id < oldest && !self.grasps.is_empty() {
            self.grasps.pop_front();
            self.first_id += 1;
        }
    }

    fn materialise(&self, entry: (u64, Augment), angles: usize) -> Sample {
        let g = &self.grasps[(entry.0 - self.first_id) as usize];
        let a = entry.1;
        let (r, c) = a.map_point(g.side, g.row as f32, g.col as f32);
        let clamp = |v: f32| (v.round().max(0.0) as usize).min(g.side - 1);
        Sample { heightmap: a.apply(&g.heightmap, g.side), row: clamp(r), col: clamp(c), angle: a.map_angle(g.angle, angles), reward: g.reward, outcome: g.outcome }
    }

    /// A batch of `size` samples; see the module note for `newest`.
    pub fn sample<R: Rng>(&self, rng: &mut R, size: usize, newest: NewestSlots, angles: usize) -> Vec<Sample> {
        assert!(!self.is_empty(), "sampling an empty buffer");
        let n = self.entries.len();
        let mut idx: Vec<usize> = (0..size).map(|_| rng.random_range(0..n)).collect();
        let newest_failed = self.grasps.back().is_some_and(|g| g.reward <= 0.0);
        let k = newest.count(newest_failed).min(size).min(n);
        for j in 0..k {
            idx[size - k + j] = n - k + j;
        }
        idx.into_iter().map(|i| self.materialise(self.entries[i], angles)).collect()
    }
}

impl ReplayBuffer {
    /// Everything in named tensors, for a checkpoint.
    pub fn to_tensors(&self) -> Vec<(String, tch::Tensor)> {
        use tch::Tensor;
        let side = self.grasps.front().map_or(0, |g| g.side) as i64;
        let maps: Vec<f32> = self.grasps.iter().flat_map(|g| g.heightmap.iter().copied()).collect();
        let g = self.grasps.len() as i64;
        let ints: Vec<i64> = self.grasps.iter().flat_map(|g| [g.row as i64, g.col as i64, g.angle as i64, g.side as i64]).collect();
        let rewards: Vec<f32> = self.grasps.iter().map(|g| g.reward).collect();
        let outcomes: Vec<i64> = self.grasps.iter().map(|g| Outcome::code(g.outcome)).collect();
        let ids: Vec<i64> = self.entries.iter().map(|e| e.0 as i64).collect();
        let aug: Vec<f32> = self.entries.iter().flat_map(|e| [e.1.rot16 as f32, e.1.t_row, e.1.t_col, e.1.flip as u8 as f32]).collect();
        vec![
            ("heightmaps".into(), Tensor::from_slice(&maps).view([g, side, side])),
            ("grasp_ints".into(), Tensor::from_slice(&ints).view([g, 4])),
            ("rewards".into(), Tensor::from_slice(&rewards)),
            ("outcomes".into(), Tensor::from_slice(&outcomes)),
            ("entry_ids".into(), Tensor::from_slice(&ids)),
            ("entry_augments".into(), Tensor::from_slice(&aug).view([-1, 4])),
            ("meta".into(), Tensor::from_slice(&[self.capacity as i64, self.first_id as i64])),
        ]
    }

    pub fn from_tensors(named: &[(String, tch::Tensor)]) -> std::result::Result<Self, String> {
        let get = |k: &str| named.iter().find(|(n, _)| n == k).map(|(_, t)| t).ok_or_else(|| format!("buffer: no '{k}'"));
        let vec_f = |t: &tch::Tensor| Vec::<f32>::try_from(&t.flatten(0, -1)).map_err(|e| e.to_string());
        let vec_i = |t: &tch::Tensor| Vec::<i64>::try_from(&t.flatten(0, -1)).map_err(|e| e.to_string());
        let meta = vec_i(get("meta")?)?;
        let ints = vec_i(get("grasp_ints")?)?;
        let rewards = vec_f(get("rewards")?)?;
        let maps = vec_f(get("heightmaps")?)?;
        let ids = vec_i(get("entry_ids")?)?;
        let aug = vec_f(get("entry_augments")?)?;
        // Buffers saved before outcomes were recorded have none: unknown.
        let outcomes = match get("outcomes") {
            Ok(t) => vec_i(t)?,
            Err(_) => vec![-1; rewards.len()],
        };
        if meta.len() != 2 || ints.len() != rewards.len() * 4 || aug.len() != ids.len() * 4 || outcomes.len() != rewards.len() {
            return Err("buffer: inconsistent sizes".into());
        }
        if meta.iter().chain(&ints).chain(&ids).any(|v| *v < 0) {
            return Err("buffer: a negative count, id, pixel, angle or side".into());
        }
        if let Some(i) = rewards.iter().position(|r| !(0.0..=1.0).contains(r)) {
            return Err(format!("buffer: grasp {i} has reward {}, not in [0, 1]", rewards[i]));
        }
        if maps.iter().any(|v| !v.is_finite()) {
            return Err("buffer: heightmaps hold NaN or infinite values".into());
        }
        let mut buf = ReplayBuffer { capacity: meta[0].max(1) as usize, first_id: meta[1] as u64, ..Default::default() };
        let mut offset = 0;
        for (i, r) in rewards.iter().enumerate() {
            let side = ints[i * 4 + 3] as usize;
            let end = offset + side * side;
            if end > maps.len() {
                return Err("buffer: heightmaps truncated".into());
            }
            buf.grasps.push_back(Grasp {
                heightmap: maps[offset..end].to_vec(),
                side,
                row: ints[i * 4] as usize,
                col: ints[i * 4 + 1] as usize,
                angle: ints[i * 4 + 2] as usize,
                reward: *r,
                outcome: Outcome::from_code(outcomes[i]).ok_or_else(|| format!("buffer: grasp {i} has outcome code {}, not -1..3", outcomes[i]))?,
            });
            offset = end;
        }
        if offset != maps.len() {
            return Err(format!("buffer: {} heights left over after the grasps' heightmaps", maps.len() - offset));
        }
        for (i, id) in ids.iter().enumerate() {
            let a = &aug[i * 4..i * 4 + 4];
            let id = *id as u64;
            if id < buf.first_id || id >= buf.first_id + buf.grasps.len() as u64 {
                return Err("buffer: an entry refers to a missing grasp".into());
            }
            let rot_ok = a[0].fract() == 0.0 && (0.0..16.0).contains(&a[0]);
            if !rot_ok || !a[1].is_finite() || !a[2].is_finite() || !(a[3] == 0.0 || a[3] == 1.0) {
                return Err(format!("buffer: entry {i} has augmentation {a:?}, not (rotation 0..15, finite shifts, flip 0 or 1)"));
            }
            buf.entries.push_back((id, Augment { rot16: a[0] as u8, t_row: a[1], t_col: a[2], flip: a[3] != 0.0 }));
        }
        Ok(buf)
    }

    /// Checks that every grasp fits an agent of heightmap `side` and `angles` angles, as a
    /// resumed run's buffer must: a buffer from a run with another view or q2 would otherwise
    /// index off the image in the first SGD step.
    pub fn check_fits(&self, side: usize, angles: usize) -> std::result::Result<(), String> {
        for (i, g) in self.grasps.iter().enumerate() {
            if g.side != side || g.heightmap.len() != side * side {
                return Err(format!("buffer: grasp {i} has a {}-px heightmap, the run's view is {side} px", g.side));
            }
            if g.row >= side || g.col >= side || g.angle >= angles {
                return Err(format!("buffer: grasp {i} at (row {}, col {}, angle {}) is outside the {side}-px image or {angles} angles", g.row, g.col, g.angle));
            }
        }
        Ok(())
    }
}
