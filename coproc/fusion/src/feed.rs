//! The one place that decides in which order inputs reach an estimator.
//!
//! The live fusion process, `phil-eval` and the simulator tests all feed through [`Feeder`], so a
//! replay is the live filter. Inputs that arrived together (one batch) are ordered by
//! [`Input::order_key`]; the EKF itself then puts every input at its stamp in its history, in
//! [`Kind`] order at equal stamps, so for it this order only decides which pose a drive sample
//! gets out first, while dead reckoning, which has no history, depends on it.

use phil_wire::{DriveSample, ImuSample, PoseEstimate, SetPose, VisionFix};

use crate::Estimator;

/// The kinds of input, in the order they take at equal stamps: the gyro is known before a reset,
/// and a reset before the drive sample it applies to (dead reckoning reads the gyro at the drive
/// sample's stamp; the EKF's history uses the same order), camera fixes last.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Imu,
    SetPose,
    Drive,
    Vision,
}

/// One input as the fusion process receives it.
#[derive(Clone, Copy, Debug)]
pub enum Input {
    Imu(ImuSample),
    SetPose(SetPose),
    Vision(VisionFix),
    Drive(DriveSample),
}

impl Input {
    pub fn kind(&self) -> Kind {
        match self {
            Input::Imu(_) => Kind::Imu,
            Input::SetPose(_) => Kind::SetPose,
            Input::Drive(_) => Kind::Drive,
            Input::Vision(_) => Kind::Vision,
        }
    }

    /// The input's stamp (co-processor clock).
    pub fn t_us(&self) -> u64 {
        match self {
            Input::Imu(s) => s.stamp.t_us,
            Input::SetPose(s) => s.stamp.t_us,
            Input::Drive(s) => s.stamp.t_us,
            Input::Vision(s) => s.stamp.t_us,
        }
    }

    /// Camera fixes last: one is tens of ms old when it arrives and rewinds the filter, so the
    /// pose for a drive sample in the same batch goes out first (the next pose has the fix; the
    /// filter's state is the same in any order). Otherwise time first, then [`Kind`].
    pub fn order_key(&self) -> (bool, u64, Kind) {
        (self.kind() == Kind::Vision, self.t_us(), self.kind())
    }
}

/// Orders a batch of inputs and hands them to an estimator.
#[derive(Debug, Default)]
pub struct Feeder {
    batch: Vec<Input>,
}

impl Feeder {
    pub fn new() -> Self {
        Self {
            batch: Vec::with_capacity(1024),
        }
    }

    /// Adds an input to the current batch.
    pub fn push(&mut self, input: Input) {
        self.batch.push(input);
    }

    pub fn is_empty(&self) -> bool {
        self.batch.is_empty()
    }

    /// Inputs in the current batch.
    pub fn len(&self) -> usize {
        self.batch.len()
    }

    /// Whether the current batch holds a camera fix.
    pub fn has_vision(&self) -> bool {
        self.batch.iter().any(|i| matches!(i, Input::Vision(_)))
    }

    /// Feeds the batch in order and empties it; `on_pose` gets each drive sample's pose.
    pub fn feed(
        &mut self,
        estimator: &mut dyn Estimator,
        mut on_pose: impl FnMut(&DriveSample, PoseEstimate),
    ) {
        self.batch.sort_by_key(Input::order_key);
        for input in self.batch.drain(..) {
            match input {
                Input::Imu(s) => estimator.on_imu(&s),
                Input::SetPose(s) => estimator.on_set_pose(&s),
                Input::Vision(s) => estimator.on_vision(&s),
                Input::Drive(s) => {
                    if let Some(pose) = estimator.on_drive(&s) {
                        on_pose(&s, pose);
                    }
                }
            }
        }
    }
}

/// Feeds a recorded stream the way the live process meets it: `(arrival, input)` pairs in
/// arrival order (µs, any clock), where everything that arrived at the same instant is one
/// batch, ordered by a [`Feeder`]. `on_pose` gets each drive sample's pose. `phil-eval` and the
/// replay tests run through this, so a replay of what the fusion process received, batch for
/// batch, gives the poses it published, bit for bit.
pub fn replay(
    estimator: &mut dyn Estimator,
    arrivals: &[(u64, Input)],
    mut on_pose: impl FnMut(&DriveSample, PoseEstimate),
) {
    let mut feeder = Feeder::new();
    for (k, (arrival, input)) in arrivals.iter().enumerate() {
        feeder.push(*input);
        if arrivals.get(k + 1).is_none_or(|next| next.0 != *arrival) {
            feeder.feed(estimator, &mut on_pose);
        }
    }
}
