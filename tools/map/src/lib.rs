//! `phil-map`: builds a tag map (WPILib `AprilTagFieldLayout`, Limelight `.fmap`) from what a
//! robot records while driving around: wheel odometry, the gyro heading, and tag corners seen
//! by its cameras, on one clock.
//!
//! One joint least-squares problem ([`solve::build_map`]) over the robot's pose at every camera
//! frame and every tag's 6-DoF pose: corner reprojection errors through each camera's model and
//! mount (Cauchy-robust, each camera's pixel noise learned from its own residuals), wheel +
//! gyro motion between consecutive frames, and a gauge the user picks ([`solve::Gauge`]).
//!
//! - [`problem`]: the input as plain data ([`MapProblem`]); every source is an adapter to it;
//! - [`recording`]: the phil recording adapter (corners, dead-reckoned track, camera config);
//! - [`dataset`]: the phil-eval-v1 directory adapter (`tags.csv` poses → corners);
//! - [`odometry`]: dead reckoning between any two instants;
//! - [`factors`]: the residuals; [`solve`]: the problem, the solver, the covariances;
//! - [`output`]: layout JSON, `.fmap`, comparison against a reference layout;
//! - [`plot`]: the map from above with uncertainty ellipses;
//! - [`practice`]: a synthetic practice space (room, tags, mapping lap, sensors) with exact truth.

pub mod dataset;
pub mod factors;
pub mod odometry;
pub mod output;
pub mod plot;
pub mod practice;
pub mod problem;
pub mod recording;
pub mod solve;

pub use problem::{HeadingSample, MapCamera, MapProblem, Observation, TrackSample, WheelSample};
pub use solve::{Gauge, MapOptions, MapResult, TagEstimate, Unplaced, build_map};
