//! # swarmpilot-sim
//!
//! The factory-inspection world of the MAPPO-LLM paper (§III): UAV motion,
//! rotary-wing energy, LoS/NLoS radio with walls, restricted zones,
//! inspection with the constraints (9b)–(9g), the team reward (10) and the
//! paper's metrics. Fast, deterministic (ChaCha8 streams, `libm`
//! transcendental functions) and batched ([`VecEnv`]).
//!
//! - [`scenario`]: scenario files and their validation;
//! - [`physics`]: one function per equation of the system model;
//! - [`env`](mod@env): the batched environment;
//! - [`baselines`]: the planners that are not learned (random, greedy,
//!   optimal) and the lower bound on inspection delay;
//! - [`diagnostics`]: where an evaluation's delay goes (time to a fault
//!   in view, from view to inspected, speed, heading, repeated visits);
//! - [`navigation`]: shortest zone-free paths (planners and flying code);
//! - [`grouping`]: group labels (the partition the actor and critic read),
//!   the deterministic heuristic grouper and partition validation;
//! - [`swarm`]: a plain snapshot of a swarm and its world (what groupers
//!   read; the simulator and the bridge both produce it).
#![warn(missing_docs)]

pub mod baselines;
pub mod diagnostics;
pub mod env;
pub mod grouping;
pub mod navigation;
pub mod physics;
pub mod scenario;
pub mod swarm;

pub use env::{EnvView, EpisodeMetrics, Layout, Step, VecEnv, ACTION_DIM};
pub use scenario::{Scenario, ScenarioError};
pub use swarm::{Swarm, UavSnapshot};
