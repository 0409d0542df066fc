//! The simulator's ground truth for the synthetic camera: the demo publishes where the robot
//! really is each tick on `phil/<instance>/sim/truth` (a [`PoseEstimate`] with only `stamp` and
//! `pose` meaningful), and a `synthetic` camera renders what it would see from there.
//!
//! ```no_run
//! use phil_coproc::camera::sim_truth::TruthPublisher;
//! use phil_wire::Pose2d;
//! let truth = TruthPublisher::new("default")?;
//! truth.publish(phil_coproc::clock::monotonic_us(), Pose2d::new(3.0, 4.0, 0.5))?;
//! # anyhow::Ok(())
//! ```

use anyhow::{Context, Result, bail};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use phil_wire::{Pose2d, PoseEstimate, Stamp};

use crate::runtime::ipc::{self, Ipc};

/// Publishes the true robot pose; create one per simulator, on the thread that publishes.
pub struct TruthPublisher {
    publisher: Publisher<Ipc, PoseEstimate, ()>,
    seq: std::cell::Cell<u32>,
    _node: Node<Ipc>,
}

impl TruthPublisher {
    pub fn new(instance: &str) -> Result<Self> {
        ipc::init_logging(&crate::runtime::logging::Log::new(instance, "sim-truth"));
        let node = ipc::create_node(instance, "sim-truth")?;
        let publisher = ipc::publisher(&node, instance, &ipc::SIM_TRUTH)?;
        Ok(Self {
            publisher,
            seq: std::cell::Cell::new(0),
            _node: node,
        })
    }

    /// The robot is at `pose` at `stamp_coproc_us` (co-processor clock, `CLOCK_MONOTONIC` µs).
    pub fn publish(&self, stamp_coproc_us: u64, pose: Pose2d) -> Result<()> {
        if !pose.is_finite() {
            bail!("truth pose is not finite: {pose:?}");
        }
        let msg = PoseEstimate {
            stamp: Stamp::coproc(stamp_coproc_us),
            pose,
            published_coproc_us: crate::runtime::clock::monotonic_us(),
            seq: self.seq.get(),
            ..Default::default()
        };
        self.seq.set(self.seq.get().wrapping_add(1));
        self.publisher
            .send_copy(msg)
            .map(|_| ())
            .context("cannot publish simulator truth")
    }
}

/// The newest truth sample, for the synthetic camera.
pub struct TruthSubscriber {
    subscriber: Subscriber<Ipc, PoseEstimate, ()>,
    latest: Option<(u64, Pose2d)>,
    _node: Node<Ipc>,
}

impl TruthSubscriber {
    pub fn new(instance: &str, role: &str) -> Result<Self> {
        let node = ipc::create_node(instance, role)?;
        let subscriber = ipc::subscriber(&node, instance, &ipc::SIM_TRUTH)?;
        Ok(Self {
            subscriber,
            latest: None,
            _node: node,
        })
    }

    /// The newest (stamp µs, pose) received so far; samples with a non-finite pose or on the
    /// wrong clock are ignored.
    pub fn latest(&mut self) -> Option<(u64, Pose2d)> {
        while let Ok(Some(s)) = self.subscriber.receive() {
            let p = *s;
            if p.pose.is_finite()
                && p.stamp.clock == phil_wire::Clock::Coproc
                && self.latest.is_none_or(|(t, _)| p.stamp.t_us >= t)
            {
                self.latest = Some((p.stamp.t_us, p.pose));
            }
        }
        self.latest
    }
}
