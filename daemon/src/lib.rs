//! scarad: the real-time daemon that owns the arm, and the pieces `scaractl` shares with it.
//!
//! The control thread ([`control_loop`]) runs the bus cycle and the controller; everything
//! else ([`server`], [`status`], [`recording`], [`planner`]) runs on the non-real-time side and talks to
//! it through the wait-free queues of [`messages`].
//!
//! With the cargo feature `sim` (the default) the daemon also carries the embedded simulated
//! arm (`embedded_sim`) and what runs on it: `scarad demo`, `scarad latency` and
//! `scarad bench-memory`. Without it, nothing of the simulator is linked.

pub mod check_config;
pub mod cli;
pub mod client;
pub mod config;
pub mod control_loop;
pub mod ctl_cli;
pub mod daemon;
#[cfg(feature = "sim")]
pub mod demo;
#[cfg(feature = "sim")]
pub mod embedded_sim;
pub mod error_text;
pub mod identify;
#[cfg(feature = "sim")]
pub mod inprocess;
#[cfg(feature = "sim")]
pub mod latency;
pub mod live;
#[cfg(feature = "sim")]
pub mod memory;
pub mod messages;
pub mod planner;
pub mod program;
pub mod protocol;
pub mod realtime;
pub mod recording;
pub mod requests;
pub mod server;
pub mod service;
pub mod status;
pub mod supervisor;
pub mod user;
pub mod zero;
