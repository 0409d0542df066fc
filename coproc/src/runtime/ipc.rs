//! iceoryx2 plumbing every process shares: the iceoryx2 config, node names, and each service's
//! name and QoS, so that whichever process creates a service creates it the same way.
//!
//! Service names are `phil/<instance>/<topic>`: two service instances on one machine (parallel
//! tests, a bench setup beside the real one) never see each other's data.

use core::fmt::Debug;
use core::marker::PhantomData;
use core::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::runtime::signals::Signals;
use phil_wire::{
    ClientEndpoint, DriveSample, FusionCounters, FusionFeed, ImuSample, PoseEstimate,
    RecordControl, RecordStatus, ServiceHealth, SetPose, TagDetections, VisionFix,
};

/// The iceoryx2 service flavour: inter-process, single-threaded ports.
pub type Ipc = ipc::Service;

/// A typed publish-subscribe topic and the subscriber buffer it needs.
pub struct Topic<T> {
    pub suffix: &'static str,
    /// Samples a subscriber can queue before the oldest is overwritten: sized for a burst of
    /// ~0.5 s at the rates the robot sends, so a briefly busy subscriber loses nothing.
    pub buffer: usize,
    /// Samples a subscriber that connects late receives at once (iceoryx2's history): the last
    /// value of a state, so a restarted process knows it without waiting for the next update.
    pub history: usize,
    _payload: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    const fn new(suffix: &'static str, buffer: usize) -> Self {
        Self::with_history(suffix, buffer, 0)
    }

    const fn with_history(suffix: &'static str, buffer: usize, history: usize) -> Self {
        Self {
            suffix,
            buffer,
            history,
            _payload: PhantomData,
        }
    }
}

/// Gateway → fusion. The histories cover the ~0.5 s a restarted fusion process needs to come
/// back: it gets what was sent meanwhile, and carries on from [`LAST_POSE`] with the wheel
/// distances the robot sent after it, so a restart loses no motion.
pub const IMU: Topic<ImuSample> = Topic::with_history("imu", 512, 128);
pub const DRIVE: Topic<DriveSample> = Topic::with_history("drive", 256, 128);
pub const SET_POSE: Topic<SetPose> = Topic::with_history("set_pose", 16, 4);
pub const VISION: Topic<VisionFix> = Topic::with_history("vision", 64, 16);
/// Fusion → publish.
pub const POSE: Topic<PoseEstimate> = Topic::new("pose", 256);
/// Publish → fusion: the last pose publish received, kept (history 1) by the process that
/// outlives a fusion restart, so the new fusion resumes from it instead of the field origin.
pub const LAST_POSE: Topic<PoseEstimate> = Topic::with_history("pose/last", 1, 1);
/// Gateway → publish. With a history of one, a restarted publish process gets the robot's
/// address as soon as the gateway next updates its connections (every datagram), not at the
/// next once-a-second broadcast.
pub const CLIENT_ENDPOINT: Topic<ClientEndpoint> = Topic::with_history("client_endpoint", 4, 1);
pub const HEALTH: Topic<ServiceHealth> = Topic::new("health", 8);
/// Camera → tools: each frame's accepted tag detections and fix (the fix itself goes to fusion
/// on [`VISION`], which the camera process publishes too).
pub const TAG_DETECTIONS: Topic<TagDetections> = Topic::new("camera/detections", 64);
/// Simulator (demo) → synthetic camera: the true robot pose each tick; see
/// [`crate::camera::sim_truth`].
pub const SIM_TRUTH: Topic<PoseEstimate> = Topic::new("sim/truth", 64);
/// What fusion did with its inputs so far, for tools (the demo); see [`FusionCounters`].
pub const FUSION_COUNTERS: Topic<FusionCounters> = Topic::new("fusion/counters", 4);
/// Supervisor → gateway: total child restarts. A plain counter until phil-wire has a message
/// for supervisor status.
pub const RESTARTS: Topic<u64> = Topic::new("supervisor/restarts", 1);

/// Fusion → record: every input fusion fed its filter and where each round's batch ended, so a
/// recording replays exactly as live (published only with `[record] enabled`). The buffer holds
/// ~1 s of inputs at 250 Hz IMU + drive, so the recorder's polling never loses one; the history
/// as much, so a recorder that subscribes after fusion's first rounds (a camera feeds fusion
/// before any robot connects) still gets the run from its `Start`.
pub const FUSION_FEED: Topic<FusionFeed> = Topic::with_history("fusion/feed", 2048, 2048);
/// Gateway → record: the robot's start/stop requests.
pub const RECORD_CONTROL: Topic<RecordControl> = Topic::new("record/control", 16);
/// Record → tools and tests (and the log): what the recorder did so far (history 1: the newest).
pub const RECORD_STATUS: Topic<RecordStatus> = Topic::with_history("record/status", 4, 1);

/// How often fusion publishes [`FusionCounters`] while inputs arrive (besides after every batch
/// with a camera fix).
pub const FUSION_COUNTERS_PERIOD_US: u64 = 200_000;

/// An iceoryx2 event service: "something is waiting for you", for the one process that listens.
/// Defined once per event like a [`Topic`], so every notifier and the listener open the same
/// service the same way.
pub struct Event {
    pub suffix: &'static str,
    /// Notifiers the service admits: every process that wakes the listener, a restarted one
    /// whose dead predecessor is not yet cleaned up, and tools.
    pub max_notifiers: usize,
    /// Listeners the service admits (one process listens; room for its restart).
    pub max_listeners: usize,
}

impl Event {
    const fn new(suffix: &'static str) -> Self {
        Self {
            suffix,
            max_notifiers: 16,
            max_listeners: 4,
        }
    }
}

/// Wakes the fusion process: new samples are waiting. Notified by the gateway and every camera.
pub const FUSION_WAKE: Event = Event::new("fusion/wake");
/// Wakes the publish process: new poses, health or a new client endpoint are waiting. Notified
/// by fusion and the gateway.
pub const PUBLISH_WAKE: Event = Event::new("publish/wake");

/// `phil/<instance>/<suffix>`.
pub fn service_name(instance: &str, suffix: &str) -> String {
    format!("phil/{instance}/{suffix}")
}

/// The iceoryx2 config, built in code and handed to every node explicitly.
///
/// iceoryx2 otherwise searches `config/iceoryx2.toml`, the user's and the system's config dirs,
/// and warns when it finds none; phil must start without warnings and must not depend on files
/// that may or may not exist on the co-processor.
pub fn iceoryx2_config() -> Config {
    let mut config = Config::default();
    // A SIGKILLed process leaves its node behind; whoever starts next removes it, so a crash never
    // blocks the next start (these are the defaults, pinned here because phil relies on them).
    config.global.node.cleanup_dead_nodes_on_creation = true;
    config.global.node.cleanup_dead_nodes_on_destruction = true;
    config.global.service.cleanup_dead_nodes_on_open = true;
    config
}

/// Sets iceoryx2's log level once per process: warnings and worse, unless `IOX2_LOG_LEVEL` says
/// otherwise (iceoryx2 itself defaults to info); its messages go out through `log`, one line each.
pub fn init_logging(log: &crate::runtime::logging::Log) {
    set_log_level_from_env_or(LogLevel::Warn);
    crate::runtime::logging::route_iceoryx2_through(log);
}

/// A node named `phil/<instance>/<role>`; signals are handled by the runtime's `signals`,
/// not iceoryx2.
pub fn create_node(instance: &str, role: &str) -> Result<Node<Ipc>> {
    let name = format!("phil/{instance}/{role}");
    let node_name =
        NodeName::new(&name).with_context(|| format!("invalid iceoryx2 node name {name:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&iceoryx2_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .with_context(|| format!("cannot create iceoryx2 node {name:?}"))
}

fn service(instance: &str, suffix: &str) -> Result<ServiceName> {
    let name = service_name(instance, suffix);
    ServiceName::new(&name).with_context(|| format!("invalid iceoryx2 service name {name:?}"))
}

type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;

fn open_topic<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    instance: &str,
    topic: &Topic<T>,
) -> Result<PubSub<T>> {
    node.service_builder(&service(instance, topic.suffix)?)
        .publish_subscribe::<T>()
        // A slow or dead subscriber must never block the publisher: overwrite its oldest sample.
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(topic.buffer)
        .history_size(topic.history)
        // Room for a restarted process whose dead predecessor is not yet cleaned up, and tools;
        // `vision` has the gateway and one publisher per camera, `imu` and `pose` a subscriber
        // per camera.
        .max_publishers(16)
        .max_subscribers(16)
        .max_nodes(32)
        .open_or_create()
        .with_context(|| {
            format!(
                "cannot open iceoryx2 service {}",
                service_name(instance, topic.suffix)
            )
        })
}

pub fn publisher<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    instance: &str,
    topic: &Topic<T>,
) -> Result<Publisher<Ipc, T, ()>> {
    open_topic(node, instance, topic)?
        .publisher_builder()
        .create()
        .with_context(|| format!("cannot create publisher on {}", topic.suffix))
}

/// How many subscribers `topic` has now (tools and tests wait for a process to be connected).
pub fn subscriber_count<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    instance: &str,
    topic: &Topic<T>,
) -> Result<usize> {
    Ok(open_topic(node, instance, topic)?
        .dynamic_config()
        .number_of_subscribers())
}

pub fn subscriber<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    instance: &str,
    topic: &Topic<T>,
) -> Result<Subscriber<Ipc, T, ()>> {
    open_topic(node, instance, topic)?
        .subscriber_builder()
        .buffer_size(topic.buffer)
        .create()
        .with_context(|| format!("cannot create subscriber on {}", topic.suffix))
}

type EventService = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

fn open_event(node: &Node<Ipc>, instance: &str, event: &Event) -> Result<EventService> {
    node.service_builder(&service(instance, event.suffix)?)
        .event()
        .max_notifiers(event.max_notifiers)
        .max_listeners(event.max_listeners)
        .max_nodes(32)
        .open_or_create()
        .with_context(|| {
            format!(
                "cannot open iceoryx2 event service {}",
                service_name(instance, event.suffix)
            )
        })
}

/// Wakes whoever listens on `event`.
pub fn notifier(node: &Node<Ipc>, instance: &str, event: &Event) -> Result<Notifier<Ipc>> {
    open_event(node, instance, event)?
        .notifier_builder()
        .create()
        .with_context(|| format!("cannot create notifier on {}", event.suffix))
}

/// The one listener of `event`; processes sleep on it through [`Wakeups`].
pub fn listener(node: &Node<Ipc>, instance: &str, event: &Event) -> Result<Listener<Ipc>> {
    open_event(node, instance, event)?
        .listener_builder()
        .create()
        .with_context(|| format!("cannot create listener on {}", event.suffix))
}

/// What [`remove_dead_nodes`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cleanup {
    pub removed: usize,
    pub failed: usize,
}

/// Removes the iceoryx2 resources (shared memory, service registrations) of every node whose
/// process died without cleaning up, e.g. after SIGKILL, so they never block the next start.
pub fn remove_dead_nodes() -> Cleanup {
    let mut cleanup = Cleanup::default();
    let _ = Node::<Ipc>::list(&iceoryx2_config(), |state| {
        if let NodeState::Dead(dead) = state {
            match dead.try_remove_stale_resources() {
                Ok(()) => cleanup.removed += 1,
                Err(_) => cleanup.failed += 1,
            }
        }
        CallbackProgression::Continue
    });
    cleanup
}

/// What a process sleeps on between batches: the listener of its wake-up event and the signal
/// pipe, both attached to one WaitSet. Owns the listener and the WaitSet; create it early (the
/// listener collects wake-ups from then on), then [`Wakeups::serve`] runs the process's rounds.
pub struct Wakeups {
    wake: Listener<Ipc>,
    waitset: WaitSet<Ipc>,
}

impl Wakeups {
    /// Listens on `event` from now on.
    pub fn listen(node: &Node<Ipc>, instance: &str, event: &Event) -> Result<Self> {
        let wake = listener(node, instance, event)?;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .context("cannot create iceoryx2 WaitSet")?;
        Ok(Self { wake, waitset })
    }

    /// Until SIGINT/SIGTERM: sleeps until a wake-up, a signal or `timeout`, then calls `round`,
    /// which looks at every input (any attachment firing, or the timeout, means: look at all).
    pub fn serve(
        &self,
        signals: &Signals,
        timeout: Duration,
        mut round: impl FnMut() -> Result<()>,
    ) -> Result<()> {
        let wake_guard = self
            .waitset
            .attach_notification(&self.wake)
            .context("cannot attach listener to WaitSet")?;
        let signal_guard = self
            .waitset
            .attach_notification(signals.wake_fd())
            .context("cannot attach signal pipe to WaitSet")?;
        while !signals.terminate_requested() {
            self.wait(&wake_guard, &signal_guard, signals, timeout)?;
            round()?;
        }
        Ok(())
    }

    /// Sleeps until a wake-up, a signal or `timeout`, then drains only what fired: every
    /// syscall counts on the pose path, and an empty pipe costs one like a full one.
    fn wait(
        &self,
        wake_guard: &WaitSetGuard<'_, '_, Ipc>,
        signal_guard: &WaitSetGuard<'_, '_, Ipc>,
        signals: &Signals,
        timeout: Duration,
    ) -> Result<()> {
        let (mut woken, mut signalled) = (false, false);
        self.waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    woken |= id.has_event_from(wake_guard);
                    signalled |= id.has_event_from(signal_guard);
                    CallbackProgression::Continue
                },
                timeout,
            )
            .context("iceoryx2 WaitSet failed")?;
        if woken {
            // Consume every pending wake-up, so the WaitSet does not fire again for them.
            let _ = self.wake.try_wait(|_| {});
        }
        if signalled {
            signals.drain();
        }
        Ok(())
    }
}
